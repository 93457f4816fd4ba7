"""The covariance of the continuous EKF, the third of the paper's Eqs. (2)::

    dP/dt = A P + P A^T - P C^T Xi^{-1} C P + Theta,      K = P C^T Xi^{-1}

integrated over a step with A and C frozen by Strang splitting into two flows that have
exact solutions:

* measurement flow ``dP/dt = -P C^T Xi^{-1} C P``: ``P(tau) = (P^{-1} + tau C^T Xi^{-1} C)^{-1}``,
  computed as ``P - P C^T (C P C^T + Xi / tau)^{-1} C P`` (a discrete Kalman update with
  measurement covariance ``Xi / tau``);
* Lyapunov flow ``dP/dt = A P + P A^T + Theta``: ``P(tau) = F P F^T + Q_d`` with
  ``F = exp(A tau)`` and ``Q_d = int_0^tau exp(A s) Theta exp(A^T s) ds`` (Van Loan's
  block exponential).

Half a step of the first, a whole step of the second, half a step of the first: second
order in dt, unconditionally stable for the stiff A of a car on tires (explicit rules on
the Riccati equation are not, at 1 ms), symmetric and positive definite by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as la


class CovarianceError(ValueError):
    """A covariance is not symmetric positive definite."""


def check_covariance(name: str, matrix: np.ndarray, size: int | None = None, *, semidefinite: bool = False
                     ) -> np.ndarray:
    """Return ``matrix`` as a float array if it is a symmetric positive-definite square matrix.

    ``semidefinite=True`` admits zero eigenvalues (a process noise ``Theta = diag(0, q)``
    when only the accelerations are uncertain, or a P0 that knows some coordinates
    exactly): the Riccati flow needs Xi to be definite, not Theta or P. The measurement
    flow ``P - P C^T (C P C^T + Xi/tau)^{-1} C P`` and the Lyapunov flow
    ``F P F^T + Q_d`` map positive semi-definite P to positive semi-definite P, and
    ``Q_d`` is definite as soon as the pair (A, Theta) is controllable (the velocities'
    noise reaches the positions through ``dz/dt = w``), so P becomes definite after one
    step.
    """
    m = np.asarray(matrix, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or (size is not None and m.shape[0] != size):
        raise CovarianceError(f"{name} must be a square matrix of size {size}, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise CovarianceError(f"{name} has non-finite entries")
    if not np.allclose(m, m.T, rtol=1e-10, atol=1e-14 * max(1.0, np.abs(m).max())):
        raise CovarianceError(f"{name} is not symmetric")
    if semidefinite:
        check_positive_semidefinite(name, m)
        return m
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        raise CovarianceError(
            f"{name} is not positive definite (smallest eigenvalue {np.linalg.eigvalsh(m).min():.3e})"
        ) from None
    return m


def check_positive_semidefinite(name: str, m: np.ndarray, where: str = "") -> None:
    """Raise :class:`CovarianceError` unless symmetric ``m`` has no eigenvalue below
    ``-1e-12 max|m|`` (rounding) and is finite."""
    where = f" {where}" if where else ""
    if not np.all(np.isfinite(m)):
        raise CovarianceError(f"{name} has non-finite entries{where}")
    try:
        np.linalg.cholesky(m)      # the usual case, and the cheap test
        return
    except np.linalg.LinAlgError:
        pass
    smallest = float(np.linalg.eigvalsh(m).min())
    if smallest < -1e-12 * max(np.abs(m).max(), np.finfo(float).tiny):
        raise CovarianceError(f"{name} is not positive semi-definite{where} (smallest eigenvalue {smallest:.3e})")


def kalman_gain(p: np.ndarray, c: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """``K = P C^T Xi^{-1}`` (Eq. 2)."""
    return la.solve(xi, c @ p, assume_a="pos").T


def measurement_flow(p: np.ndarray, c: np.ndarray, xi: np.ndarray, tau: float) -> np.ndarray:
    """Exact solution of ``dP/dt = -P C^T Xi^{-1} C P`` over ``tau``."""
    pct = p @ c.T
    s = c @ pct + xi / tau
    out = p - pct @ la.solve(s, pct.T, assume_a="pos")
    return 0.5 * (out + out.T)


@dataclass(frozen=True)
class LyapunovTransition:
    """``P -> F P F^T + Q_d``: the Lyapunov flow over one step for a frozen A.

    ``F = exp(A tau)`` and ``Q_d`` depend on A, Theta and tau only; the observer keeps
    them while its linearization is unchanged, so the block exponential is computed once
    per refresh of A, not once per step.
    """

    f: np.ndarray
    q_d: np.ndarray

    @classmethod
    def of(cls, a: np.ndarray, theta: np.ndarray, tau: float) -> LyapunovTransition:
        """Van Loan's block exponential ``exp([[-A, Theta], [0, A^T]] tau)``."""
        n = a.shape[0]
        block = np.zeros((2 * n, 2 * n))
        block[:n, :n] = -a
        block[:n, n:] = theta
        block[n:, n:] = a.T
        e = la.expm(block * tau)
        f = np.ascontiguousarray(e[n:, n:].T)
        q_d = f @ e[:n, n:]
        return cls(f, 0.5 * (q_d + q_d.T))

    def apply(self, p: np.ndarray) -> np.ndarray:
        out = self.f @ p @ self.f.T + self.q_d
        return 0.5 * (out + out.T)


def lyapunov_flow(p: np.ndarray, a: np.ndarray, theta: np.ndarray, tau: float) -> np.ndarray:
    """Exact solution of ``dP/dt = A P + P A^T + Theta`` over ``tau`` (Van Loan)."""
    return LyapunovTransition.of(a, theta, tau).apply(p)


def riccati_step(p: np.ndarray, a: np.ndarray, c: np.ndarray, theta: np.ndarray, xi: np.ndarray,
                 dt: float, transition: LyapunovTransition | None = None) -> np.ndarray:
    """Advance P by dt with A and C frozen (Strang splitting, see the module docstring).

    ``transition``: the Lyapunov flow of (A, Theta, dt) if already computed.
    """
    transition = transition or LyapunovTransition.of(a, theta, dt)
    p = measurement_flow(p, c, xi, 0.5 * dt)
    p = transition.apply(p)
    return measurement_flow(p, c, xi, 0.5 * dt)
