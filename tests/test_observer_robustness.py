"""An online observer that survives bad data: innovations, gate, atomic updates, wrong starts."""

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from observer.car.covariances import ObserverCovariances
from observer.filters.ekf import EKFObserver, TwoSizeObserver
from observer.filters.filter_interface import InnovationGate, one_blas_thread
from observer.integrator import NewtonError, TrapezoidalIntegrator
from observer.natural.matrix_r import PositionProblemError
from observer.natural.mechanisms import four_bar
from observer.car.perturbed_start import perturbed_start
from observer.car.simulate import car_observer, model_static_state
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters
from vehicle.prototype import Prototype

DT = 1e-3
THETA0 = np.pi / 2 + 0.4
XI = np.array([[1e-9]])          # sigma = 1 mrad per sample


def _observer(cls=EKFObserver, **kw):
    mech = four_bar()
    kw = {"theta": np.diag([1e-8, 1e-2]), "xi": XI, "p0": np.diag([1e-6, 1e-4]), **kw}
    return cls(mech.kinematics, np.array([THETA0]), np.array([0.0]), DT, **kw)


@pytest.fixture(scope="module")
def truth():
    integ = TrapezoidalIntegrator(four_bar().kinematics, np.array([THETA0]), np.array([0.0]), DT,
                                  acceleration_tol=1e-6)
    out = []
    for _ in range(200):
        integ.step()
        out.append((integ.t, integ.z.copy()))
    return out


@pytest.mark.parametrize("cls", [EKFObserver, TwoSizeObserver])
def test_every_estimate_carries_its_innovation_and_nis(truth, cls):
    obs = _observer(cls)
    for t, z in truth[:20]:
        est = obs.update(t, z)
    inn = est.innovation
    assert inn is not None and inn.channels.tolist() == [0] and inn.accepted.tolist() == [True]
    assert inn.covariance.shape == (1, 1) and inn.covariance[0, 0] > XI[0, 0] / DT
    np.testing.assert_allclose(inn.standardized, inn.value / np.sqrt(inn.covariance[0, 0]))
    assert inn.nis == pytest.approx(inn.value[0] ** 2 / inn.covariance[0, 0])
    assert est.rejected == () and not est.predict_only and inn.dof == 1


def test_an_outlier_is_gated_named_and_not_followed(truth):
    obs, ref = _observer(), _observer()
    for t, z in truth[:50]:
        obs.update(t, z)
        ref.update(t, z)
    t, z = truth[50]
    est = obs.update(t, z + 1.0)                     # 1000 sigma
    free = ref.update(t, None)
    assert [r.name for r in est.rejected] == ["z[0]"] and "gate" in est.rejected[0].reason
    assert est.predict_only and "every channel rejected" in est.notes[0]
    assert abs(est.innovation.standardized[0]) > 100 and not est.innovation.accepted[0]
    np.testing.assert_allclose(est.z, free.z, rtol=0, atol=1e-12)     # as if the sample were missing
    assert obs.counters["rejected_channels"] == 1
    # and the next good samples are used again
    for t, z in truth[51:60]:
        est = obs.update(t, z)
    assert est.rejected == () and abs(est.z[0] - z[0]) < 1e-4


def test_the_gate_can_be_turned_off(truth):
    obs = _observer(gate=InnovationGate(enabled=False))
    for t, z in truth[:10]:
        obs.update(t, z)
    t, z = truth[10]
    assert obs.update(t, z + 0.01).rejected == ()


def test_a_non_finite_channel_is_a_missing_channel(truth):
    obs = _observer()
    obs.update(*truth[0])
    t, z = truth[1]
    est = obs.update(t, np.array([np.nan]))
    assert est.rejected[0].reason == "non-finite value" and est.predict_only
    assert est.innovation.channels.size == 0 and est.innovation.nis == 0.0


def test_a_failed_update_changes_nothing_and_a_retry_gives_the_same_result(truth, monkeypatch):
    """The old observer propagated P before the step and again on a retry."""
    obs, ref = _observer(), _observer()
    for t, z in truth[:5]:
        obs.update(t, z)
        ref.update(t, z)
    before = (obs.t, obs.z.copy(), obs.w.copy(), obs.p.copy(), dict(obs.counters))
    solve = obs.kinematics.kinematics

    def failing(*args, **kwargs):
        raise PositionProblemError("position problem did not converge (test)")

    monkeypatch.setattr(obs.kinematics, "kinematics", failing)
    t, z = truth[5]
    with pytest.raises(NewtonError, match="failed without the measurement too"):
        obs.update(t, z)
    assert obs.t == before[0]
    np.testing.assert_array_equal(obs.z, before[1])
    np.testing.assert_array_equal(obs.w, before[2])
    np.testing.assert_array_equal(obs.p, before[3])
    assert obs.counters["steps"] == before[4]["steps"]
    monkeypatch.setattr(obs.kinematics, "kinematics", solve)
    a, b = obs.update(t, z), ref.update(t, z)
    np.testing.assert_array_equal(a.p, b.p)
    np.testing.assert_array_equal(a.z, b.z)


def test_a_step_that_fails_with_the_measurement_is_retried_predict_only(truth, monkeypatch):
    obs = _observer()
    for t, z in truth[:5]:
        obs.update(t, z)
    real = EKFObserver._step_impl

    def fail_with_measurement(self, t, correction, prior):
        if correction.channels:
            raise NewtonError("observer Newton-Raphson did not converge (test)")
        return real(self, t, correction, prior)

    monkeypatch.setattr(EKFObserver, "_step_impl", fail_with_measurement)
    t, z = truth[5]
    est = obs.update(t, z)
    assert est.predict_only and "retried" not in est.notes[0] and "without it (predict-only)" in est.notes[0]
    assert obs.counters["newton_failures"] == 1 and obs.t == t


def test_semidefinite_process_noise_and_initial_covariance_are_accepted(truth):
    """Theta = diag(0, q): only the accelerations are uncertain; P0 knows the velocity."""
    obs = _observer(theta=np.diag([0.0, 1e-2]))
    obs2 = EKFObserver(four_bar().kinematics, np.array([THETA0]), np.array([0.0]), DT, theta=np.diag([0.0, 1e-2]),
                       xi=XI, p0=np.diag([1e-6, 0.0]))
    for t, z in truth[:100]:
        e1, e2 = obs.update(t, z), obs2.update(t, z)
    for e in (e1, e2):
        assert np.linalg.eigvalsh(e.p).min() > 0.0          # definite after the first steps
        assert abs(e.z[0] - z[0]) < 1e-5


def test_an_update_runs_on_one_blas_thread(truth, monkeypatch):
    obs = _observer()
    seen = []
    real = EKFObserver._update

    def spy(self, t, y):
        seen.extend(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")
        return real(self, t, y)

    monkeypatch.setattr(EKFObserver, "_update", spy)
    obs.update(*truth[0])
    assert seen and set(seen) == {1}


def test_one_blas_thread_nested_sets_and_restores_once():
    """Inside, every BLAS library runs one thread; an inner exit keeps that, and only the
    outermost exit restores the threads the block found (here 2), also after an error."""
    def threads():
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    with threadpool_limits(limits=2, user_api="blas"):
        assert threads() == {2}
        with one_blas_thread():
            assert threads() == {1}
            with one_blas_thread():
                assert threads() == {1}
            assert threads() == {1}           # the inner exit does not restore
        assert threads() == {2}
        with pytest.raises(RuntimeError):
            with one_blas_thread():
                with one_blas_thread():
                    raise RuntimeError("inside")
        assert threads() == {2}               # restored on the way out of an error too
        with one_blas_thread():
            assert threads() == {1}           # and entered afresh after it


# ----------------------------------------------------------------------------- the car
@pytest.fixture(scope="module")
def car_truth():
    return Prototype(load_parameters(), load_maneuver(), DT).simulate(0.25)


def test_car_survives_single_outliers_of_1_m(car_truth):
    """p1_z and d_fl +1 m at one sample each: both gated, named, and the estimate stays on
    the prototype (before: 86 mm off and a Newton failure 24 ms later, and an error at once)."""
    _, obs = car_observer(load_parameters(variant="model"), load_maneuver(), DT)
    y = car_truth.channels.copy()
    y[100, 2] += 1.0          # p1_z
    y[150, 6] += 1.0          # d_fl
    errors = []
    for k in range(1, len(car_truth.time)):
        est = obs.update(float(car_truth.time[k]), y[k])
        if k in (100, 150):
            assert [r.name for r in est.rejected] == ["p1_z" if k == 100 else "d_fl"]
        errors.append(np.abs(est.z - car_truth.channels[k]))
    after = np.array(errors[99:])
    assert after[:, 2].max() < 1e-3 and after[:, 6].max() < 1e-3


def test_car_converges_from_a_displaced_start(car_truth):
    """5 cm high, 2 deg of roll, 1 m/s too fast, with a P0 that covers it: within 0.15 s
    the estimate is on the prototype (measured: 1e-5 m after 0.1 s)."""
    params = load_parameters(variant="model")
    cov = ObserverCovariances(initial_position_std=0.05, initial_velocity_std=1.0)
    car, rest = car_observer(params, load_maneuver(), DT, covariances=cov)
    z0, w0 = perturbed_start(car, rest.z, height_m=0.05, roll_rad=np.radians(2.0), speed_m_s=1.0)
    _, obs = car_observer(params, load_maneuver(), DT, covariances=cov, z0=z0, w0=w0)
    assert abs(obs.z[2] - car_truth.channels[0, 2]) > 0.03     # p1 is at the front axle, the CoM rose 5 cm
    for k in range(1, len(car_truth.time)):
        est = obs.update(float(car_truth.time[k]), car_truth.channels[k])
    err = np.abs(est.z - car_truth.channels[-1])
    assert err[:10].max() < 1e-3 and abs(est.w[0] - car_truth.com_velocity[-1, 0]) < 0.02


def test_perturbed_start_keeps_the_wheels_on_the_road():
    params = load_parameters(variant="model")
    car, rest = car_observer(params, load_maneuver(), DT)
    z0, w0 = perturbed_start(car, rest.z, height_m=0.04, roll_rad=0.03, pitch_rad=-0.02, speed_m_s=2.0)
    k = car.kinematics
    q_rest = k.kinematics(car.system.coordinates.initial_vector(), rest.z, np.zeros(14), 0.0).q
    q = k.kinematics(q_rest, z0, w0, 0.0).q
    centres = [c.knuckle.origin + 2 for c in car.corners]
    np.testing.assert_allclose(q[centres], q_rest[centres], atol=1e-9)
    assert z0[5] == pytest.approx(np.sin(0.03) * np.cos(0.0), abs=2e-3)   # v2_z ~ roll
    assert w0[0] == 2.0 and np.all(w0[10:] > 0)
    with pytest.raises(ValueError, match="height_m"):
        perturbed_start(car, rest.z, height_m=np.nan)
    assert model_static_state(car) is not None


def test_a_predict_only_step_that_fails_is_made_in_substeps(truth, monkeypatch):
    """The last resort: the model alone, in 2, 4 or 8 substeps, from the same estimate."""
    obs, ref = _observer(), _observer()
    for t, z in truth[:5]:
        obs.update(t, z)
        ref.update(t, z)

    def always_fails(self, t, correction, prior):
        raise NewtonError("observer Newton-Raphson did not converge (test)")

    monkeypatch.setattr(EKFObserver, "_step_impl", always_fails)
    t, z = truth[5]
    est = obs.update(t, z)
    assert est.predict_only and "2 substeps" in est.notes[-1]
    assert obs.counters["substepped_predictions"] == 1 and obs.t == t
    # the model's own step from the same estimate, within the trapezoidal rule's error
    assert abs(est.z[0] - ref.update(t, None).z[0]) < 1e-7
