"""Block triangular form of a sparse square matrix: which small blocks to factor.

The dependent block ``Phi_d`` of a natural-coordinate mechanism is sparse and, after a
permutation of rows and columns, block LOWER triangular with small diagonal blocks: the
car's chassis conditions involve only chassis coordinates, the rack's the rack and the
chassis, each corner's the chassis, the rack and its own knuckle and wheel. For such a
matrix ``A = P^T L Q^T`` with ``L`` block lower triangular,

    det A = +-prod_b det L_bb

so A is nonsingular exactly when every diagonal block is, and ``A x = b`` is solved by
block forward substitution, ``x_b = L_bb^{-1} (b_b - sum_{c<b} L_bc x_c)``: a dense LU
with partial pivoting of each diagonal block (a few of size 6-18 for the car instead of
one of 81), and the couplings as sparse products.

The permutation is the classic two-stage one (Duff's): a maximum matching of rows to
columns puts a structural nonzero on the diagonal; the strongly connected components of
the graph "equation k involves unknown l" are the diagonal blocks, ordered so that each
block needs only unknowns of blocks before it. It depends on the sparsity pattern alone,
computed once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, maximum_bipartite_matching


class StructurallySingularError(ValueError):
    """The sparsity pattern admits no nonzero diagonal: the matrix is singular for any values."""


@dataclass(frozen=True)
class BlockTriangularOrder:
    """``A[row_order][:, column_order]`` is block lower triangular with blocks at ``offsets``.

    ``offsets`` has one entry more than there are blocks: block b spans the permuted
    indices ``offsets[b]:offsets[b + 1]``.
    """

    row_order: np.ndarray
    column_order: np.ndarray
    offsets: np.ndarray

    @property
    def block_sizes(self) -> np.ndarray:
        return np.diff(self.offsets)


def block_triangular_order(pattern: sp.spmatrix | np.ndarray) -> BlockTriangularOrder:
    """The block lower triangular form of a square sparsity pattern (module docstring).

    Raises
    ------
    StructurallySingularError
        If no perfect matching exists (naming how many rows cannot be matched).
    """
    a = sp.csr_matrix(pattern, dtype=float)
    a.data[:] = 1.0
    m, n = a.shape
    if m != n:
        raise ValueError(f"block triangular form needs a square pattern, got {m} x {n}")
    # column matched to each row: A[k, match[k]] != 0
    match = maximum_bipartite_matching(a, perm_type="column")
    unmatched = int(np.sum(match < 0))
    if unmatched:
        raise StructurallySingularError(f"{unmatched} of {m} rows have no column of their own: structurally singular")
    # B = A[:, match]: B[k, k] != 0; edge k -> l when equation k involves unknown l
    b = a[:, match].tocsr()
    count, labels = connected_components(b, directed=True, connection="strong")
    order = _topological_blocks(b, labels, count)
    rows = np.concatenate([np.flatnonzero(labels == c) for c in order])
    offsets = np.concatenate([[0], np.cumsum([np.sum(labels == c) for c in order])]).astype(np.int64)
    return BlockTriangularOrder(rows.astype(np.int64), np.asarray(match)[rows].astype(np.int64), offsets)


def _topological_blocks(b: sp.csr_matrix, labels: np.ndarray, count: int) -> list[int]:
    """Components in an order where every block needs only earlier ones (depth-first)."""
    needs: list[set[int]] = [set() for _ in range(count)]
    coo = b.tocoo()
    for k, l in zip(coo.row, coo.col):
        if labels[k] != labels[l]:
            needs[labels[k]].add(int(labels[l]))
    order: list[int] = []
    state = np.zeros(count, dtype=int)   # 0 new, 1 on the stack, 2 done
    for root in range(count):
        if state[root]:
            continue
        stack = [(root, iter(sorted(needs[root])))]
        state[root] = 1
        while stack:
            node, it = stack[-1]
            child = next(it, None)
            if child is None:
                stack.pop()
                state[node] = 2
                order.append(node)
            elif state[child] == 0:
                state[child] = 1
                stack.append((child, iter(sorted(needs[child]))))
    return order
