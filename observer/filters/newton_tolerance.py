"""The observer's Newton tolerance, from the model error its filter admits.

The trapezoidal step's Newton-Raphson stops when the leftover in the accelerations is
below ``acceleration_tol`` (:func:`observer.trapezoidal.position_tolerance`). For the
model alone that tolerance is a choice of accuracy (``DEFAULT_ACCELERATION_TOL``,
1e-4). An observer states its own: Theta's velocity block, the intensity ``theta_w``
((m/s)^2/s or (rad/s)^2/s), says the model's velocities random-walk by
``sqrt(theta_w dt)`` per step, i.e. by an unknown acceleration of standard deviation::

    a_theta = sqrt(theta_w / dt)

over each step. Solving the step's equations far below ``a_theta`` buys nothing the
filter can keep; :func:`process_noise_acceleration_tol` stops at::

    acceleration_tol = max(DEFAULT_ACCELERATION_TOL, SHARE_OF_PROCESS_NOISE * min a_theta)

(the smallest over the velocity states, so the best-known velocity sets it; a zero
variance, a velocity known exactly, leaves the model's tolerance).

The continuous EKF (:class:`~observer.filters.ekf.EKFObserver`, the paper's) and the UKF
(:class:`~observer.filters.unscented.UnscentedObserver`, whose sigma points step with the
same Theta) take it by default; the EKF of discrete measurements keeps the model's 1e-4
(below); ``acceleration_tol=`` overrides either.

On the car (Theta's velocities 0.3 per sqrt(s), dt = 1 ms: ``a_theta = 9.5``, tolerance
9.5e-3) the noise of the paper's channels makes every step's first Newton correction
about 5e6 tolerances of 1e-4 in size, from which the modified Newton contracts by about
0.01 per iteration: each sample's kick moves the velocities, and with them the Jacobian,
about 1 % off the held one (a full Newton would contract quadratically from there).
One-off paired runs over the default maneuver, one update of each observer in turn, 1e-4
against this tolerance:

* noisy paper channels: 3.395 -> 2.833 Newton iterations per step, CPU per update 0.920;
  the RMS errors of the Fig. 4 quantities against the prototype equal to 4 digits (at
  1e-2, two noise seeds; the seed-to-seed spread is 2-4 %);
* the prototype's exact channels: 1.203 -> 1.004, CPU 0.961, the errors equal to 4 digits;
* the UKF on the car (``studies.filter_comparison``, the first 0.3 s): 44.8 -> 27.0 ms of
  CPU per step, its errors equal to the digits shown;
* the ``esc`` set (the EKF of discrete measurements): 1.502 -> 1.117, CPU 0.947, but its
  roll error grew on each of the 5 seeds of ``studies.sensor_sets`` (iso3888: +0.6 % to
  +8.5 %) and its yaw-rate error on each (+0.5 % to +6 %, and +47 % on one seed): so the
  discrete observer keeps the model's tolerance.
"""

from __future__ import annotations

import numpy as np

from observer.trapezoidal import DEFAULT_ACCELERATION_TOL

#: the observer's Newton tolerance as a share of the acceleration its process noise admits per step
SHARE_OF_PROCESS_NOISE = 1e-3


def process_noise_acceleration_tol(velocity_intensity: np.ndarray, dt: float) -> float:
    """``acceleration_tol`` of the module docstring.

    Parameters
    ----------
    velocity_intensity
        The diagonal of Theta's velocity block, ``theta_w`` (non-negative).
    dt
        The filter's time step (positive).
    """
    theta_w = np.asarray(velocity_intensity, dtype=float)
    if theta_w.size == 0:
        return DEFAULT_ACCELERATION_TOL
    return max(DEFAULT_ACCELERATION_TOL, SHARE_OF_PROCESS_NOISE * float(np.sqrt(np.min(theta_w) / dt)))
