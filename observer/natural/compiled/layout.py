"""A built multibody system as flat arrays, for the compiled kernels.

What :mod:`observer.natural.constraints` stores as sparse matrices and expression objects
is laid out here as plain integer and float arrays (numba takes named tuples of arrays):

* quadratic constraints in the factored form their builder records,
  ``Phi_k = sum factor (a . b) + sum 1/2 v q_i q_j + offset_k - f_k(t)`` with a, b linear
  3-vectors (a distance constraint is one dot product of two 8-term expressions, where
  its Hessian has 384 entries: the car's constraints have 7183);
* angle constraints as the ids of their ``u, a, b`` expressions in an
  :class:`ExpressionTable` (every linear 3-vector ``sum coef q[s:s+3] + const`` that a
  kernel evaluates), the angle coordinate, and the coordinate blocks the position problem
  seeds from the angle;
* the block triangular order of the dependent block ``Phi_d``
  (:mod:`observer.natural.block_triangular`) from the structural pattern of ``Phi_q``,
  with the couplings below the diagonal blocks as a list of entries;
* the constant mass matrix in compressed sparse rows, and the gravity forces.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from numba import types
from numba.experimental import structref

from observer.natural.block_triangular import block_triangular_order
from observer.natural.coordinates import Linear3
from observer.natural.matrix_r import MatrixR


class Expressions(NamedTuple):
    """Linear 3-vectors: expression e is ``sum_t coef[t] q[start[t]:start[t]+3] + const[e]``
    over ``t`` in ``ptr[e]:ptr[e+1]``."""

    ptr: np.ndarray
    start: np.ndarray
    coef: np.ndarray
    const: np.ndarray


class ExpressionTable:
    """Collects :class:`~observer.natural.coordinates.Linear3` expressions; :meth:`arrays` lays them out."""

    def __init__(self) -> None:
        self._items: list[Linear3] = []

    def add(self, expr: Linear3) -> int:
        """The id of ``expr`` in the table."""
        self._items.append(expr)
        return len(self._items) - 1

    def arrays(self) -> Expressions:
        ptr = np.zeros(len(self._items) + 1, dtype=np.int64)
        starts, coefs = [], []
        for e, expr in enumerate(self._items):
            for coef, start in expr.terms:
                starts.append(start)
                coefs.append(coef)
            ptr[e + 1] = len(starts)
        const = np.array([expr.const for expr in self._items], dtype=float).reshape(len(self._items), 3)
        return Expressions(ptr, np.array(starts, dtype=np.int64), np.array(coefs, dtype=float), const)


class UnsupportedSystemError(ValueError):
    """The compiled path cannot take this system (the reference path can)."""


class SystemArrays(NamedTuple):
    """The constraint, mass and kinematic structure of a system (module docstring)."""

    n: int
    iz: np.ndarray                 # independent coordinates
    id: np.ndarray                 # dependent coordinates
    m_quadratic: int
    dot_row: np.ndarray            # Phi_k += factor a.b: row, expression ids of a and b, factor
    dot_a: np.ndarray
    dot_b: np.ndarray
    dot_factor: np.ndarray
    scalar_row: np.ndarray         # Phi_k += 1/2 v q_i q_j
    scalar_i: np.ndarray
    scalar_j: np.ndarray
    scalar_v: np.ndarray
    quad_offset: np.ndarray        # offset_k
    driver_rows: np.ndarray        # rows with a time function f_k(t)
    angle_theta: np.ndarray        # angle coordinate of each angle constraint
    angle_expr: np.ndarray         # (count, 3): expression ids of u, a, b
    seed_start: np.ndarray         # (count, 2): block of u and of w set from theta (-1: none)
    seed_coef: np.ndarray          # (count, 2)
    expressions: Expressions
    row_order: np.ndarray          # block triangular order of Phi_d: constraint rows
    col_order: np.ndarray          # ... and positions in ``id``
    block_offsets: np.ndarray
    block_data: np.ndarray         # start of each diagonal block in the flat LU storage
    lower_row: np.ndarray          # entries below the diagonal blocks: permuted row and column,
    lower_col: np.ndarray          # and where they are in Phi_q (constraint row, coordinate)
    lower_src_row: np.ndarray
    lower_src_col: np.ndarray
    mass_ptr: np.ndarray           # M in compressed sparse rows
    mass_idx: np.ndarray
    mass_val: np.ndarray
    gravity_force: np.ndarray


def jacobian_pattern(kinematics: MatrixR) -> sp.csr_matrix:
    """The structural nonzeros of ``Phi_q`` (every entry the equations can make nonzero)."""
    system = kinematics.system
    quad, angles = system.quadratic, system.angles
    rows, cols = [], []
    for row, i, _j, _v in quad._h:
        rows.append(row)
        cols.append(i)
    b = sp.coo_matrix(quad.b)
    rows += b.row.tolist()
    cols += b.col.tolist()
    for k, item in enumerate(angles.items):
        row = quad.size + k
        for expr in (item.u, item.a, item.b):
            for _coef, start in expr.terms:
                rows += [row] * 3
                cols += [start, start + 1, start + 2]
        rows.append(row)
        cols.append(item.theta)
    m = system.constraint_count
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(m, system.n))


def system_arrays(kinematics: MatrixR) -> SystemArrays:
    """Lay out ``kinematics.system`` (built) for the kernels.

    Raises
    ------
    UnsupportedSystemError
        If the constraints are redundant (the compiled path factors ``Phi_d`` by blocks,
        which needs it square and nonsingular; the reference path handles redundancy).
    """
    system = kinematics.system
    if kinematics.redundant:
        raise UnsupportedSystemError(f"the system has {kinematics.redundant} redundant constraints: "
                         "the compiled kinematics need a square Phi_d")
    table = ExpressionTable()
    quad, angles = system.quadratic, system.angles
    dots = [(row, table.add(a), table.add(b), factor) for row, a, b, factor in quad._dots]
    dot = np.array(dots, dtype=float).reshape(-1, 4)
    scalar = np.array(quad._scalar, dtype=float).reshape(-1, 4)
    offset = np.zeros(quad.size)
    for row, value in quad._offsets:
        offset[row] += value

    angle_expr = np.array([[table.add(x.u), table.add(x.a), table.add(x.b)] for x in angles.items],
                          dtype=np.int64).reshape(-1, 3)
    seed_start = -np.ones((angles.size, 2), dtype=np.int64)
    seed_coef = np.zeros((angles.size, 2))
    for k, item in enumerate(angles.items):
        for col, expr in enumerate((item.u, item.w)):
            # the reference seeds a block only where the expression is one block and no constant
            if expr is not None and len(expr.terms) == 1 and not any(expr.const):
                seed_coef[k, col], seed_start[k, col] = expr.terms[0]

    pattern = jacobian_pattern(kinematics)
    dependent = pattern[:, kinematics.id]
    order = block_triangular_order(dependent)
    position = np.empty(len(kinematics.id), dtype=np.int64)       # permuted row of a constraint
    position[order.row_order] = np.arange(len(order.row_order))
    column = np.empty(len(kinematics.id), dtype=np.int64)         # permuted column of an id position
    column[order.column_order] = np.arange(len(order.column_order))
    block_of = np.repeat(np.arange(len(order.offsets) - 1), order.block_sizes)
    coo = dependent.tocoo()
    lower = [(position[r], column[c], r, kinematics.id[c]) for r, c in zip(coo.row, coo.col)
             if block_of[column[c]] < block_of[position[r]]]
    lower.sort()
    lower_arr = np.array(lower, dtype=np.int64).reshape(-1, 4)
    sizes = order.block_sizes
    block_data = np.concatenate([[0], np.cumsum(sizes * sizes)]).astype(np.int64)

    mass = sp.csr_matrix(system.mass)
    return SystemArrays(
        n=system.n, iz=kinematics.iz.astype(np.int64), id=kinematics.id.astype(np.int64),
        m_quadratic=quad.size,
        dot_row=dot[:, 0].astype(np.int64), dot_a=dot[:, 1].astype(np.int64), dot_b=dot[:, 2].astype(np.int64),
        dot_factor=dot[:, 3].copy(),
        scalar_row=scalar[:, 0].astype(np.int64), scalar_i=scalar[:, 1].astype(np.int64),
        scalar_j=scalar[:, 2].astype(np.int64), scalar_v=scalar[:, 3].copy(),
        quad_offset=offset, driver_rows=quad.driver_rows,
        angle_theta=np.array([x.theta for x in angles.items], dtype=np.int64),
        angle_expr=angle_expr, seed_start=seed_start, seed_coef=seed_coef, expressions=table.arrays(),
        row_order=order.row_order, col_order=order.column_order, block_offsets=order.offsets, block_data=block_data,
        lower_row=lower_arr[:, 0].copy(), lower_col=lower_arr[:, 1].copy(),
        lower_src_row=lower_arr[:, 2].copy(), lower_src_col=lower_arr[:, 3].copy(),
        mass_ptr=mass.indptr.astype(np.int64), mass_idx=mass.indices.astype(np.int64),
        mass_val=mass.data.astype(float), gravity_force=system.gravity_force.copy(),
    )


class ForceArrays(NamedTuple):
    """The force elements of a system as compiled groups (:mod:`observer.natural.compiled.force_kernels`)."""

    kernels: tuple
    fdata: tuple
    idata: tuple
    n_inputs: int
    input_functions: tuple     # (offset, count, function of t) of every group with time inputs

    def inputs(self, t: float) -> np.ndarray:
        """The groups' time-dependent values at t, in one vector.

        Raises
        ------
        ValueError
            A group's function gave other than its count of values.
        """
        out = np.zeros(self.n_inputs)
        for offset, count, function in self.input_functions:
            values = function(t)
            if len(values) != count:
                raise ValueError(f"the force inputs at t = {t!r} s: the group at offset {offset} gave "
                                 f"{len(values)} values for its {count}")
            for i, value in enumerate(values):     # a few values: cheaper than a slice from a list
                out[offset + i] = value
        return out


class UnsupportedForceError(UnsupportedSystemError):
    """A force element has no compiled form (its class offers no ``compiled``)."""


def force_arrays(elements) -> ForceArrays:
    """The elements grouped by kind, each kind laid out by its ``compiled(elements)`` class method.

    Raises
    ------
    UnsupportedForceError
        Naming the element kinds that have no compiled form.
    """
    kinds: dict[type, list] = {}
    missing = []
    for element in elements:
        if hasattr(type(element), "compiled"):
            kinds.setdefault(type(element), []).append(element)
        else:
            missing.append(type(element).__name__)
    if missing:
        raise UnsupportedForceError(f"force elements without a compiled form: {sorted(set(missing))}")
    groups = [group for kind, items in kinds.items() for group in kind.compiled(items)]
    kernels, fdata, idata, functions = [], [], [], []
    offset = 0
    for group in groups:
        ints = np.array(group.idata, dtype=np.int64).copy()
        ints[0] = offset
        if group.n_inputs:
            functions.append((offset, group.n_inputs, group.inputs))
            offset += group.n_inputs
        kernels.append(group.kernel)
        fdata.append(np.ascontiguousarray(group.fdata, dtype=float))
        idata.append(ints)
    return ForceArrays(tuple(kernels), tuple(fdata), tuple(idata), offset, tuple(functions))


# ------------------------------------------------------------------------------------
# what the kernels receive: one structure, unboxed as a pointer (a named tuple of some
# forty arrays costs about 5 us to unbox per call, a tuple of first-class functions 60 us)
@structref.register
class _CompiledSystemType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class CompiledSystem(structref.StructRefProxy):
    """:class:`SystemArrays` and :class:`ForceArrays` as one numba structure (see :func:`compiled_system`)."""


_FORCE_FIELDS = ("kernels", "fdata", "idata")
structref.define_proxy(CompiledSystem, _CompiledSystemType, list(SystemArrays._fields) + list(_FORCE_FIELDS))


def compiled_system(arrays: SystemArrays, forces: ForceArrays) -> CompiledSystem:
    """The structure the kernels take: the system's arrays, its force kernels and their data."""
    kernels, fdata, idata = forces.kernels, forces.fdata, forces.idata
    if not kernels:            # an empty tuple has no element type to call through
        from observer.natural.compiled.force_kernels import no_force_kernel
        kernels, fdata, idata = (no_force_kernel,), (np.zeros(0),), (np.zeros(1, dtype=np.int64),)
    return CompiledSystem(*arrays, kernels, fdata, idata)
