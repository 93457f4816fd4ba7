"""The online interface every state observer of this package offers.

One measurement in, one estimate out::

    estimate = observer.update(t, y)      # y: the n_i sensor channels at t, or None

so that the same object serves a recorded run (:func:`observer.simulate.simulate_observer`,
``studies.filter_comparison``) and a live sensor stream. The time step is fixed: ``t`` must
be one ``dt`` after the last estimate; a missing sample is ``y=None``, a predict-only step.
Implementations: :class:`observer.ekf.EKFObserver` (continuous EKF, n_i, Eq. 19),
:class:`observer.ekf.TwoSizeObserver` (2 n_i) and :class:`observer.unscented.UnscentedObserver`
(discrete UKF, filterpy).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from observer.matrix_r import KinematicState, MatrixR


class MeasurementError(ValueError):
    """A measurement sample is malformed: wrong size, NaN/Inf, or out of time order."""


@dataclass(frozen=True)
class Estimate:
    """One observer output: time, independent positions and velocities, covariance."""

    t: float
    z: np.ndarray
    w: np.ndarray
    p: np.ndarray
    newton_iterations: int


class StateObserver(Protocol):
    """What a recording loop or a live stream needs of an observer.

    ``state`` is the full kinematic state of the current estimate (for the measured and
    recorded quantities), ``dw`` its independent accelerations, ``counters`` the work done
    (at least ``steps`` and ``newton_iterations``).
    """

    kinematics: MatrixR
    t: float
    z: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    state: KinematicState
    counters: dict[str, int]

    def update(self, t: float, y: np.ndarray | None) -> Estimate: ...


def check_measurement(t: float, y: np.ndarray | None, t_last: float, dt: float, size: int) -> np.ndarray | None:
    """Validate one sample before it reaches a filter.

    Parameters
    ----------
    t
        Time stamp of the sample; must be ``t_last + dt`` (relative tolerance 1e-9).
    y
        The sample: None (missing, a predict-only step) or ``size`` finite values.
    t_last, dt
        Time of the last estimate and the fixed step.
    size
        Number of channels, n_i.

    Returns
    -------
    ``y`` as a float array, or None.

    Raises
    ------
    MeasurementError
        Naming the offending time stamp, shape or channels.
    """
    expected = t_last + dt
    if not np.isfinite(t) or abs(t - expected) > 1e-9 * max(1.0, abs(t)):
        raise MeasurementError(
            f"measurement at t = {t!r} s: expected the next sample at t = {expected:.9g} s "
            f"(fixed step {dt} s, time stamps must increase by it)"
        )
    if y is None:
        return None
    y = np.asarray(y, dtype=float)
    if y.shape != (size,):
        raise MeasurementError(f"measurement at t = {t:.6f} s has shape {y.shape}, expected ({size},)")
    if not np.all(np.isfinite(y)):
        bad = np.flatnonzero(~np.isfinite(y)).tolist()
        raise MeasurementError(
            f"measurement at t = {t:.6f} s has non-finite channels {bad}: pass y=None for a predict-only step"
        )
    return y
