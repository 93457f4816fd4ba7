"""Static equilibrium of a matrix-R system: ``Qbar(z) = 0`` at rest.

Directions along which the applied forces vanish identically at rest (a car on its tires:
road-plane translation, yaw, wheel spins) are neutral; they are held at their given values
and the equilibrium is solved in the others by Newton-Raphson with a forward-difference
Jacobian of Qbar.
"""

from __future__ import annotations

import numpy as np

from observer.natural.matrix_r import KinematicState, MatrixR


class StaticEquilibriumError(RuntimeError):
    """Newton-Raphson on the static equilibrium did not converge."""


def static_equilibrium(
    kinematics: MatrixR,
    z0: np.ndarray,
    free: tuple[int, ...],
    t: float = 0.0,
    tol: float = 1e-9,
    max_iter: int = 30,
    fd_step: float = 1e-7,
) -> tuple[KinematicState, int]:
    """Solve ``Qbar[free](z) = 0`` with ``zd = 0``; ``free`` indexes z.

    Returns the kinematic state at equilibrium and the number of Newton iterations.
    """
    z = np.asarray(z0, dtype=float).copy()
    free_idx = np.asarray(free, dtype=int)
    zero = np.zeros_like(z)
    q_guess = kinematics.system.coordinates.initial_vector()

    def qbar(zz: np.ndarray) -> tuple[np.ndarray, KinematicState]:
        state = kinematics.kinematics(q_guess, zz, zero, t)
        return kinematics.projected(state)[1], state

    for it in range(max_iter):
        residual, state = qbar(z)
        q_guess = state.q
        jac = np.empty((free_idx.size, free_idx.size))
        for j, k in enumerate(free_idx):
            dz = np.zeros_like(z)
            dz[k] = fd_step
            jac[:, j] = (qbar(z + dz)[0][free_idx] - residual[free_idx]) / fd_step
        step = np.linalg.solve(jac, -residual[free_idx])
        z[free_idx] += step
        if np.max(np.abs(step)) < tol:
            return qbar(z)[1], it + 1
    raise StaticEquilibriumError(
        f"static equilibrium did not converge in {max_iter} iterations: last correction "
        f"{np.max(np.abs(step)):.3e}, residual {np.max(np.abs(residual[free_idx])):.3e}"
    )
