"""A refresh of the EKF's linearization done in parts, one part per update.

The state matrix of Eq. (9) by forward differences, ``A = df/dx`` with
``f = (w, Mbar^{-1} Qbar)``, costs one kinematic and acceleration evaluation per column of
``dzdd/dz`` and of ``dzdd/dw`` (2 n_i of them), and its P flow over a step a block
exponential of size 4 n_i (:class:`~observer.filters.riccati.LyapunovTransition`). Done
at one update, that is several times an update's own cost: the latency spike of every
refresh. Spread over ``parts`` updates instead, part ``i < parts - 1`` computes the column
pairs ``j`` in the i-th of ``parts - 1`` equal shares of ``0 .. n_i - 1``, each at that
update's state::

    dz[:, j] = (zdd(q + eps R e_j, w) - zdd(q, w)) / eps
    dw[:, j] = (zdd(q, w + eps e_j) - zdd(q, w)) / eps

and the last part takes ``Mbar`` at its state, assembles ``A`` from the columns and
computes the P flow. The columns thus come from up to ``parts - 1`` consecutive states, a
few milliseconds apart, as the linearization in use is anyway up to ``refresh_every``
steps old; with ``parts = 1`` the whole refresh is one part at one state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RefreshInParts:
    """The columns of ``dzdd/dz`` and ``dzdd/dw`` gathered so far, and which part is next.

    Parameters
    ----------
    n
        Number of independent coordinates (the columns of each block).
    parts
        Updates the refresh is spread over (at least 1).
    """

    n: int
    parts: int
    dz: np.ndarray = field(init=False, repr=False)
    dw: np.ndarray = field(init=False, repr=False)
    done: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if self.parts < 1:
            raise ValueError(f"parts = {self.parts!r} must be at least 1")
        self.dz = np.empty((self.n, self.n))
        self.dw = np.empty((self.n, self.n))
        shares = max(self.parts - 1, 1)
        bounds = [round(i * self.n / shares) for i in range(shares + 1)]
        self._columns = [(bounds[i], bounds[i + 1]) for i in range(shares)]
        if self.parts > 1:
            self._columns.append((self.n, self.n))    # the last part: no columns, the assembly

    @property
    def columns(self) -> tuple[int, int]:
        """``(j0, j1)``: the columns the next part computes."""
        return self._columns[self.done]

    @property
    def last(self) -> bool:
        """Whether the next part is the last one (it assembles A)."""
        return self.done == self.parts - 1

    def store(self, dz: np.ndarray, dw: np.ndarray) -> None:
        """Keep the next part's columns (``n x (j1 - j0)`` each) and move on to the part after it."""
        j0, j1 = self.columns
        self.dz[:, j0:j1] = dz
        self.dw[:, j0:j1] = dw
        self.done += 1
