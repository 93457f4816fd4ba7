"""Dense LU and Cholesky solves by direct LAPACK calls, for the observer's hot path.

The matrices here are small (the dependent block of Phi_q is 81 x 81 for the car, Mbar
14 x 14) and are factored and solved thousands of times per simulated second; the
per-call overhead of :func:`scipy.linalg.lu_solve` and friends (argument checks, batch
dispatch) costs several times the solve itself at this size. ``?getrf/?getrs`` and
``?potrf/?potrs`` are called directly, with the same results.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack


class LUFactor:
    """``A = P L U`` of a square matrix; :meth:`solve` gives ``A^{-1} b``.

    Raises
    ------
    numpy.linalg.LinAlgError
        If A is exactly singular (a zero pivot), naming the pivot.
    """

    __slots__ = ("lu", "piv")

    def __init__(self, a: np.ndarray) -> None:
        self.lu, self.piv, info = lapack.dgetrf(a)
        if info > 0:
            raise np.linalg.LinAlgError(f"matrix is singular: zero pivot U[{info - 1}, {info - 1}]")
        if info < 0:
            raise ValueError(f"dgetrf: illegal argument {-info}")

    def solve(self, b: np.ndarray) -> np.ndarray:
        x, info = lapack.dgetrs(self.lu, self.piv, b)
        if info < 0:
            raise ValueError(f"dgetrs: illegal argument {-info}")
        return x


class CholeskyFactor:
    """``A = L L^T`` of a symmetric positive-definite matrix; :meth:`solve` gives ``A^{-1} b``.

    Raises
    ------
    numpy.linalg.LinAlgError
        If A is not positive definite (names the leading minor that fails).
    """

    __slots__ = ("c",)

    def __init__(self, a: np.ndarray) -> None:
        self.c, info = lapack.dpotrf(a, lower=False, clean=False)
        if info > 0:
            raise np.linalg.LinAlgError(f"matrix is not positive definite: leading minor {info} fails")
        if info < 0:
            raise ValueError(f"dpotrf: illegal argument {-info}")

    def solve(self, b: np.ndarray) -> np.ndarray:
        x, info = lapack.dpotrs(self.c, b, lower=False)
        if info < 0:
            raise ValueError(f"dpotrs: illegal argument {-info}")
        return x
