"""Newton's starting points for a trapezoidal step: the trapezoidal z_{n+1} with dw
extrapolated, and the configuration there.

A pure function on arrays, with no numba in it, so that the reference step
(:func:`observer.trapezoidal.predict_positions`) and the compiled kernels
(:mod:`observer.natural.compiled.step_kernel`,
:mod:`observer.filters.coordinate_update_kernel`, which compile this source) start alike.

Newton-Raphson converges to the trapezoidal rule's z_{n+1}, not to the exact z(t_{n+1}).
The rule (Eqs. 14-17) on ``dz/dt = w`` and ``dw/dt``, with ``zd = w`` (the model; an
observer's ``zd`` carries its correction), gives it as::

    z_{n+1} = z_n + dt zd_n + dt^2/4 (dw_n + dw_{n+1})

so the prediction needs only ``dw_{n+1}``, here extrapolated linearly from the last two
steps, ``dw_{n+1} ~ 2 dw_n - dw_{n-1}``::

    z- = z_n + dt zd_n + dt^2/2 dw_n + dt^2/4 (dw_n - dw_{n-1})

Its error is ``dt^2/4`` times that of the extrapolation, ``dt^4/4 d^4z/dt^4``. A Taylor step
of the exact solution to third order (``dt^2/6`` in place of ``dt^2/4``) is as close to
z(t_{n+1}) but misses the trapezoidal z_{n+1} by the rule's local error, ``dt^3/12 d^3z/dt^3``.
On the car's model, over 0.3-2 s of the maneuver, the first Newton correction was 3.5
tolerances (median) with the Taylor step against 0.07 here; over the first 3 s, 1.30 Newton
iterations per step against 1.00; over the whole maneuver 1.45 against 1.11
(``python -m studies.benchmark``). Without ``dw_{n-1}`` (the first
step, or after a discrete update moved the state) the step is ``dw_{n+1} ~ dw_n``.

The position problem at z- starts from the Taylor step of q, moved onto z- along R::

    q_T = q_n + dt qd_n + dt^2/2 qdd_n,        q- = q_T + R_n (z- - q_T[iz])

``q_T[iz]`` is the Taylor step of z with ``w``, where z- steps with ``zd`` (an observer's
carries ``-K1 Delta``) and its own dw term: the dependent coordinates of q_T alone sit
``R (z- - q_T[iz])`` off the solution, to first order. On the paper's observer at 3 s of
the maneuver that was 8.8e-6 in the residual of Phi (4 position iterations to 1e-11) against
about 1e-15 with the move (none).
"""

from __future__ import annotations


def predicted_positions(z, zd, dw, dw_previous, has_previous: bool, dt: float):
    """``z-`` of the module docstring (``dw_previous`` is read only if ``has_previous``)."""
    pred = z + dt * zd + 0.5 * dt**2 * dw
    if has_previous:
        pred = pred + 0.25 * dt**2 * (dw - dw_previous)
    return pred


def predicted_configuration(q, qd, qdd, r, iz, z_predicted, dt: float):
    """``q-`` of the module docstring: where the position problem at ``z_predicted`` starts."""
    taylor = q + dt * qd + 0.5 * dt**2 * qdd
    return taylor + r @ (z_predicted - taylor[iz])
