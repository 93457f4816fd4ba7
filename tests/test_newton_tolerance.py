"""The observer's Newton tolerance from its process noise (observer.filters.newton_tolerance)."""

import numpy as np
import pytest

from observer.filters.ekf import EKFObserver
from observer.filters.unscented import UnscentedObserver
from observer.filters.newton_tolerance import SHARE_OF_PROCESS_NOISE, process_noise_acceleration_tol
from observer.integrator import TrapezoidalIntegrator
from observer.natural.mechanisms import four_bar
from observer.trapezoidal import DEFAULT_ACCELERATION_TOL

DT = 1e-3
THETA0 = np.pi / 2 + 0.4
FOUR_BAR_THETA = np.diag([1e-8, 1e-2])


def test_the_tolerance_is_a_share_of_the_acceleration_the_process_noise_admits_per_step():
    # the car's Theta: velocities 0.3 per sqrt(s), so sqrt(0.09 / 1e-3) = sqrt(90) m/s^2 per step
    assert process_noise_acceleration_tol(np.full(14, 0.09), 1e-3) == pytest.approx(1e-3 * np.sqrt(90.0), rel=1e-15)
    assert SHARE_OF_PROCESS_NOISE == 1e-3
    # the best-known velocity sets it
    assert process_noise_acceleration_tol(np.array([0.09, 0.0009]), 1e-3) == pytest.approx(1e-3 * np.sqrt(0.9))
    # halving the step multiplies it by sqrt(2)
    assert (process_noise_acceleration_tol(np.full(3, 0.09), 5e-4)
            == pytest.approx(np.sqrt(2.0) * process_noise_acceleration_tol(np.full(3, 0.09), 1e-3)))


def test_a_velocity_known_exactly_or_little_process_noise_keeps_the_model_tolerance():
    assert process_noise_acceleration_tol(np.array([0.09, 0.0]), 1e-3) == DEFAULT_ACCELERATION_TOL
    assert process_noise_acceleration_tol(np.array([1e-12]), 1e-3) == DEFAULT_ACCELERATION_TOL
    assert process_noise_acceleration_tol(np.zeros(0), 1e-3) == DEFAULT_ACCELERATION_TOL


def _observer(**kw) -> EKFObserver:
    return EKFObserver(four_bar().kinematics, np.array([THETA0]), np.array([0.0]), DT, theta=FOUR_BAR_THETA,
                       xi=np.array([[1e-6 * DT]]), p0=np.diag([1e-4, 1e-2]), **kw)


def test_the_observer_takes_it_from_theta_unless_given_one():
    assert _observer().acceleration_tol == pytest.approx(1e-3 * np.sqrt(1e-2 / DT))
    assert _observer(acceleration_tol=1e-7).acceleration_tol == 1e-7
    assert _observer(measurement="discrete").acceleration_tol == DEFAULT_ACCELERATION_TOL   # see ekf.EKFObserver
    with pytest.raises(ValueError, match=r"acceleration_tol = -1\.0"):
        _observer(acceleration_tol=-1.0)


@pytest.mark.parametrize("tol, expected", [(None, 1e-3 * np.sqrt(1e-2 / DT)), (1e-7, 1e-7)])
def test_the_unscented_filter_takes_the_same_rule(tol, expected):
    ukf = UnscentedObserver(four_bar().kinematics, np.array([THETA0]), np.array([0.0]), DT, theta=FOUR_BAR_THETA,
                            xi=np.array([[1e-6 * DT]]), p0=np.diag([1e-4, 1e-2]), acceleration_tol=tol)
    assert ukf.acceleration_tol == pytest.approx(expected, rel=1e-15)
    with pytest.raises(ValueError, match=r"acceleration_tol = 0\.0"):
        UnscentedObserver(four_bar().kinematics, np.array([THETA0]), np.array([0.0]), DT, theta=FOUR_BAR_THETA,
                          xi=np.array([[1e-6 * DT]]), p0=np.diag([1e-4, 1e-2]), acceleration_tol=0.0)


def test_on_noisy_samples_it_moves_the_estimate_by_a_small_part_of_its_standard_deviation():
    """The four-bar swinging, its angle sampled with 1 mrad of noise at every step: the
    estimate at the Theta tolerance (3.2e-3 rad/s^2) against one solved to 1e-10, over
    0.8 s, with fewer Newton iterations."""
    steps = 800
    integ = TrapezoidalIntegrator(four_bar().kinematics, np.array([THETA0]), np.array([0.0]), DT,
                                  acceleration_tol=1e-8)
    truth = []
    for _ in range(steps):
        integ.step()
        truth.append((integ.t, integ.z.copy()))
    rng = np.random.default_rng(20261221)
    samples = [(t, z + 1e-3 * rng.normal(size=1)) for t, z in truth]
    loose, tight = _observer(), _observer(acceleration_tol=1e-10)
    gap, std = 0.0, np.inf
    for t, y in samples:
        a, b = loose.update(t, y), tight.update(t, y)
        gap = max(gap, abs(a.z[0] - b.z[0]))
        std = min(std, float(np.sqrt(a.p[0, 0])))
    assert gap < 1e-3 * std
    assert loose.counters["newton_iterations"] < tight.counters["newton_iterations"]
