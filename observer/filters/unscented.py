"""A discrete unscented Kalman filter on the matrix-R model, beside the continuous EKF.

It has the online interface of :class:`observer.filters.ekf.EKFObserver` (``update(t, y)``
returning an :class:`~observer.filters.ekf.Estimate`), so that a recording loop written for the
EKF runs it unchanged. The filter is filterpy's ``UnscentedKalmanFilter`` with
``MerweScaledSigmaPoints``; this module supplies the model.

Model, in the symbols of :mod:`observer.filters.ekf` and :mod:`observer.integrator`
---------------------------------------------------------------------------
State ``x = (z, w)`` of size ``n = 2 n_i``. Process, one step ``t_k -> t_k + dt``::

    x_{k+1} = f_d(x_k) + process noise,       covariance Q_d
    y_{k+1} = h(x_{k+1}) + sensor noise,      covariance R_d

with h any of the sensors of :mod:`observer.sensors` (the paper's ``h = z``, ``C = [I 0]``,
Eq. 11, by default); a sample is ``{sensor: values}`` as for the EKF. filterpy draws the
update's sigma points anew from ``(x-, P-)``; h is evaluated at each of them through its
own kinematics at ``t_{k+1}`` (position, velocity and, for an accelerometer, acceleration
problems and the model's accelerations), or read from z where every sensor of the sample
is an independent coordinate (the paper's).

with ``f_d`` one step of the model's trapezoidal rule, Eqs. (14)-(20) with the Kalman
terms zero: from ``(z_k, w_k)`` the position and velocity problems give ``q_k`` (seeded
at the current estimate's q moved onto ``z_k`` along R) and Eq. (6) gives ``dw_k = Mbar^{-1} Qbar``; then
``g(z_{k+1}) = dt^2/4 [Mbar dw - Qbar]_{k+1} = 0`` (Eq. 19) is solved by Newton-Raphson
and ``w_{k+1} = 2/dt z_{k+1} - (2/dt z_k + w_k)`` (Eq. 15).

Discrete covariances from the EKF's continuous ones
---------------------------------------------------
* ``Q_d = Theta dt``. Theta is the intensity of the white process noise of the
  continuous model ``dx/dt = f(x) + noise``; over one step it adds
  ``int_0^dt exp(A s) Theta exp(A^T s) ds = Theta dt + (A Theta + Theta A^T) dt^2/2 + O(dt^3)``
  (the ``Q_d`` of :func:`observer.filters.riccati.lyapunov_flow`). The UKF forms no A, so it keeps
  the first-order term.
* ``R_d = Xi / dt``. Xi is the intensity of the continuous measurement noise; a sample
  that averages it over the sampling period dt has the variance ``Xi / dt``. Conversely
  :class:`observer.car.covariances.ObserverCovariances` sets ``Xi = sigma^2 dt`` for a
  sensor of standard deviation sigma per sample, so that ``R_d = sigma^2``.

The unscented filter
--------------------
Merwe's scaled sigma points with ``lambda = alpha^2 (n + kappa) - n``::

    chi_0 = x,    chi_{i}, chi_{n+i} = x +- [sqrt((n + lambda) P)]_i
    Wm_0 = lambda / (n + lambda),    Wc_0 = Wm_0 + 1 - alpha^2 + beta,
    Wm_i = Wc_i = 1 / (2 (n + lambda))

predict: ``x- = sum Wm_i f_d(chi_i)``, ``P- = sum Wc_i (f_d(chi_i) - x-)(f_d(chi_i) - x-)^T + Q_d``;
update, with ``h_i = h(chi_i)`` the sigma points' outputs and ``y- = sum Wm_i h_i``::

    S = sum Wc_i (h_i - y-)(h_i - y-)^T + R_d,   P_xy = sum Wc_i (chi_i - x-)(h_i - y-)^T,
    K = P_xy S^{-1},   x = x- + K (y - y-),   P = P- - K S K^T

(for the paper's linear h the transform is exact: ``y- = C x-``, ``S = C P- C^T + R_d``).
The gate acts on the channels present before the update, with this S.

Defaults ``alpha = 1, beta = 2, kappa = 0`` give ``lambda = 0``: every weight is
non-negative (``Wm_0 = 0``, ``Wc_0 = 2``), so ``P-`` is positive definite by
construction, and the sigma points lie ``sqrt(n)`` standard deviations from the mean. A
small alpha concentrates them (closer to the EKF's linearization) but makes ``Wm_0`` and
``Wc_0`` large and negative: the sigma-point steps' Newton error (``tol``) then reaches
the mean multiplied by about ``1 / alpha^2``, and ``P-`` may lose definiteness. On the
car at rest the default spread is too wide for the model itself: the default P0 puts
sigma points ``sqrt(28) x 0.1 = 0.53`` rad/s of wheel spin (or m/s of suspension
velocity) from the mean, where the trapezoidal Newton of the tire law at standstill does
not converge; ``studies.filter_comparison`` uses ``alpha = 0.1`` there.

Cost: every step integrates ``2 n + 1`` sigma points, each a kinematic solution and a
trapezoidal step of the model, against one step (plus the Riccati equation) for the EKF.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from filterpy.kalman import unscented_transform
from scipy.linalg import block_diag as la_block_diag

from observer.compiled_trapezoidal import step_function
from observer.filters.filter_interface import (
    Estimate, InnovationGate, MeasurementError, check_time, find_blas_libraries, innovation, one_blas_thread,
)
from observer.filters.newton_tolerance import process_noise_acceleration_tol
from observer.filters.riccati import CovarianceError, check_covariance
from observer.filters.state_layout import StateLayout
from observer.natural.matrix_r import KinematicState, MatrixR, PositionProblemError
from observer.natural.step_prediction import predicted_configuration
from observer.sensors.kinds import CoordinateSensor, coordinate_sensor
from observer.sensors.measurement import (
    MeasurementPoint, Sensor, check_sample, sensor_output, sensor_table,
)
from observer.trapezoidal import Correction, NewtonError, StepStart, TangentBlocks


class SigmaPointError(NewtonError):
    """A sigma point's model step failed (position problem, Newton, singular mass, NaN)."""


def discrete_covariances(theta: np.ndarray, xi: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete process and measurement covariances of the continuous intensities.

    Parameters
    ----------
    theta, xi
        Process and measurement noise intensities of the continuous EKF.
    dt
        Sampling period.

    Returns
    -------
    ``Q_d = Theta dt`` and ``R_d = Xi / dt`` (see the module docstring for why).
    """
    return theta * dt, xi / dt


def make_unscented_filter(
    fx: Callable[..., np.ndarray], hx: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, p0: np.ndarray,
    q_d: np.ndarray, r_d: np.ndarray, dt: float, alpha: float, beta: float, kappa: float,
) -> UnscentedKalmanFilter:
    """filterpy's UKF with Merwe's scaled sigma points, set to a first estimate.

    Parameters
    ----------
    fx, hx
        Process model ``fx(x, dt, **kw) -> x`` and measurement model ``hx(x) -> y``.
    x0, p0
        Initial mean and covariance.
    q_d, r_d
        Discrete process and measurement covariances.
    dt
        Step passed to ``fx``.
    alpha, beta, kappa
        Sigma-point parameters (module docstring).
    """
    n = len(x0)
    points = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa)
    ukf = UnscentedKalmanFilter(dim_x=n, dim_z=r_d.shape[0], dt=dt, hx=hx, fx=fx, points=points)
    ukf.x = np.array(x0, dtype=float)
    ukf.P = np.array(p0, dtype=float)
    ukf.Q = np.array(q_d, dtype=float)
    ukf.R = np.array(r_d, dtype=float)
    return ukf


@dataclass
class UnscentedObserver:
    """Discrete unscented Kalman filter on the matrix-R model (see the module docstring).

    Parameters
    ----------
    kinematics
        Matrix-R solvers of the model.
    z0, w0
        Initial estimate of the independent positions and velocities.
    dt
        Fixed time step (the filter's; a sensor may sample less often).
    theta, xi, p0
        The EKF's continuous process noise intensity (2n_i square), the paper's sensors'
        measurement intensity (n_i square, or None with ``sensors``) and the initial
        covariance (2n_i square, SPD); converted to ``Q_d = Theta dt``, ``R_d = Xi / dt``.
    t0
        Time of the initial estimate.
    alpha, beta, kappa
        Merwe's sigma-point parameters: spread (``0 < alpha <= 1``), prior knowledge of
        the distribution (2 is optimal for a Gaussian) and secondary scaling.
    acceleration_tol, max_iter, fd_step
        Newton tolerance on the accelerations, iteration limit and force-difference step
        of the sigma-point steps (:func:`~observer.trapezoidal.trapezoidal_step`). None
        (default): from Theta, as the EKF's (:mod:`observer.filters.newton_tolerance`).
    gate
        Per-channel chi-square gate on the innovation ``y - y-`` with the unscented S.
    names
        Channel names of the paper's sensors (with ``xi``; default ``z[i]``).
    sensors
        Measurement models instead of ``xi`` (:mod:`observer.sensors`).
    set_inputs
        ``set_inputs(t, u)`` gives the model its inputs at t (see
        :class:`~observer.filters.ekf.EKFObserver`).

    A sigma point that cannot be stepped fails the prediction, which does not depend on
    the sample, so there is no predict-only retry: the update raises
    :class:`SigmaPointError` and leaves the estimate and P as they were. Theta may be
    positive semi-definite; P0 must be definite (filterpy's sigma points take its
    Cholesky factor).
    """

    kinematics: MatrixR
    z0: np.ndarray
    w0: np.ndarray
    dt: float
    theta: np.ndarray
    xi: np.ndarray | None
    p0: np.ndarray
    t0: float = 0.0
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    acceleration_tol: float | None = None
    max_iter: int = 60
    fd_step: float = 1e-7
    gate: InnovationGate = InnovationGate()
    names: Sequence[str] | None = None
    sensors: Sequence[Sensor] | Mapping[str, Sensor] | None = None
    set_inputs: Callable[[float, Any], None] | None = None
    counters: dict[str, int] = field(default_factory=lambda: {
        "steps": 0, "sigma_point_steps": 0, "newton_iterations": 0, "predict_only_steps": 0,
        "tangent_evaluations": 0, "rejected_channels": 0})

    def __post_init__(self) -> None:
        ni = self.kinematics.n_independent
        find_blas_libraries()      # now, not in the first update
        self.layout = StateLayout(ni)
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"time step dt = {self.dt!r} must be positive")
        if not (0.0 < self.alpha <= 1.0):
            raise ValueError(f"alpha = {self.alpha!r} must be in (0, 1]")
        if not (self.layout.size + self.kappa > 0.0 and np.isfinite(self.beta)):
            raise ValueError(f"kappa = {self.kappa!r} must exceed -2 n_i = {-self.layout.size}; beta = {self.beta!r}")
        self.theta = check_covariance("Theta", self.theta, self.layout.size, semidefinite=True)
        if self.acceleration_tol is None:
            self.acceleration_tol = process_noise_acceleration_tol(np.diag(self.theta)[self.layout.w], self.dt)
        if not (np.isfinite(self.acceleration_tol) and self.acceleration_tol > 0.0):
            raise ValueError(f"acceleration_tol = {self.acceleration_tol!r} must be positive")
        self.p0 = check_covariance("P0", self.p0, self.layout.size)
        if (self.xi is None) == (self.sensors is None):
            raise ValueError("give either xi (the paper's sensors h = z) or sensors, not both or neither")
        if self.sensors is None:
            xi = check_covariance("Xi", self.xi, ni)
            self.sensors = {"z": coordinate_sensor(self.kinematics, "z", self.names, xi / self.dt)}
        elif not isinstance(self.sensors, Mapping):
            self.sensors = sensor_table(list(self.sensors))
        self.q_d = self.theta * self.dt
        self.t = self.t0
        q0 = self.kinematics.system.coordinates.initial_vector()
        self.state = self.kinematics.kinematics(q0, np.asarray(self.z0, float), np.asarray(self.w0, float), self.t0)
        self.z = self.state.q[self.kinematics.iz].copy()
        self.w = np.asarray(self.w0, dtype=float).copy()
        self.dw = self.kinematics.accelerations(self.state)
        self._tangent: TangentBlocks | None = None
        self._sigma_index = 0
        self._sigma_outputs: np.ndarray | None = None
        # R of the filter object is replaced at each update by the channels used
        self.filter = make_unscented_filter(self._propagate, self._sigma_output, np.concatenate([self.z, self.w]),
                                            self.p0, self.q_d, np.eye(1), self.dt,
                                            self.alpha, self.beta, self.kappa)

    @property
    def p(self) -> np.ndarray:
        """The filter's covariance P (2n_i square)."""
        return self.filter.P

    # ------------------------------------------------------------------ the model
    def _refresh_tangent(self, state: KinematicState) -> TangentBlocks:
        """The force part of the sigma-point steps' tangent (Eq. 10's K R, C R)."""
        self.counters["tangent_evaluations"] += 1
        _, rkr, rcr = self.kinematics.projected_stiffness_damping(state, self.fd_step)
        return TangentBlocks(rkr, rcr)

    def _propagate(self, x: np.ndarray, dt: float, t: float) -> np.ndarray:
        """``f_d(x)``: one trapezoidal step of the model from ``x = (z, w)`` at ``t`` (Eqs. 14-20)."""
        lay, k = self.layout, self.kinematics
        index, self._sigma_index = self._sigma_index, self._sigma_index + 1
        z, w = x[lay.z], x[lay.w]
        try:
            state = k.kinematics(self._seed(z, 0.0), z, w, t)      # Eqs. (3)-(4), seeded at the estimate
            start = StepStart(t, state, state.q[k.iz], w, w, k.accelerations(state))   # Eq. (6)
            result = step_function(k)(k, start, t + dt, dt, Correction.none(lay.n_z), self._tangent,
                                      self._refresh_tangent, self.acceleration_tol, self.max_iter)
        except (PositionProblemError, NewtonError, np.linalg.LinAlgError) as exc:
            raise SigmaPointError(self._sigma_message(index, t, z, w, str(exc))) from exc
        self._tangent = result.tangent
        self.counters["newton_iterations"] += result.iterations
        out = np.concatenate([result.z, result.w])
        if not np.all(np.isfinite(out)):
            raise SigmaPointError(self._sigma_message(index, t, z, w, "non-finite state at the step's end"))
        return out

    def _outputs(self, sample: dict[str, np.ndarray], sigmas: np.ndarray, t: float) -> np.ndarray:
        """The sensors of ``sample`` at each sigma point ``(z, w)`` at ``t``, stacked ``(2n + 1, m)``."""
        k, lay = self.kinematics, self.layout
        position = {int(q): i for i, q in enumerate(k.iz)}
        sensors = [self.sensors[g] for g in sample]
        if all(isinstance(s, CoordinateSensor) and all(i in position for i in s.index) for s in sensors):
            columns = [position[i] for s in sensors for i in s.index]     # h = z[columns]
            return sigmas[:, lay.z][:, columns]
        accelerations = any(s.level >= 2 for s in sensors)
        rows = []
        for x in sigmas:
            try:
                state = k.kinematics(self._seed(x[lay.z], self.dt), x[lay.z], x[lay.w], t)
                point = MeasurementPoint(k, state, k.accelerations(state) if accelerations else None)
            except (PositionProblemError, np.linalg.LinAlgError) as exc:
                raise SigmaPointError(f"UKF: a sigma point of the update at t = {t:.6f} s has no kinematic "
                                      f"solution for its sensors: {exc}") from exc
            rows.append(np.concatenate([sensor_output(sensor, point) for sensor in sensors]))
        return np.array(rows)

    def _sigma_output(self, x: np.ndarray) -> np.ndarray:
        """``h`` of the sigma point filterpy asks for next, on the channels used (in order)."""
        index, self._sigma_index = self._sigma_index, self._sigma_index + 1
        return self._sigma_outputs[index]

    def _sigma_message(self, index: int, t: float, z: np.ndarray, w: np.ndarray, why: str) -> str:
        return (f"UKF sigma point {index} of {2 * self.layout.size + 1} failed in the step "
                f"t = {t:.6f} -> {t + self.dt:.6f} s (|z - z_mean| = {np.max(np.abs(z - self.z)):.3e}, "
                f"|w - w_mean| = {np.max(np.abs(w - self.w)):.3e}): {why}; a smaller alpha or P "
                f"brings the sigma points closer to the mean")

    def _check_p(self, t: float, stage: str) -> None:
        try:
            np.linalg.cholesky(self.filter.P)
        except np.linalg.LinAlgError:
            raise CovarianceError(f"UKF covariance P lost positive definiteness at t = {t:.6f} s ({stage})") from None

    def _predict(self, t: float) -> None:
        """Sigma points through f_d from the estimate at ``self.t``: x- and P- at ``t``."""
        self._sigma_index = 0
        try:
            self.filter.predict(t=self.t)
        except np.linalg.LinAlgError as exc:   # filterpy's Cholesky of (n + lambda) P
            raise CovarianceError(f"UKF covariance P is not positive definite at t = {t:.6f} s: {exc}") from None
        self.counters["sigma_point_steps"] += self._sigma_index
        self._check_p(t, "prediction")

    def _mean_state(self, t: float) -> KinematicState:
        """The kinematics at the new mean (seeded as :meth:`_seed`)."""
        x, lay = self.filter.x, self.layout
        return self.kinematics.kinematics(self._seed(x[lay.z], self.dt), x[lay.z], x[lay.w], t)

    def _seed(self, z: np.ndarray, dt: float) -> np.ndarray:
        """Where the position problem at ``z`` starts: the estimate's q stepped over ``dt`` by
        Taylor and moved onto z along R (:func:`~observer.natural.step_prediction.predicted_configuration`;
        ``dt = 0`` for the sigma points of the estimate's own instant)."""
        s = self.state
        return predicted_configuration(s.q, s.qd, s.r @ self.dw + s.c, s.r, self.kinematics.iz, z, dt)

    # ------------------------------------------------------------------ online API
    def run_deferred(self) -> bool:
        """The UKF leaves no work for after its estimate (it has no linearization to
        refresh): False (:meth:`observer.filters.ekf.EKFObserver.run_deferred`)."""
        return False

    def update(self, t: float, y: Mapping[str, np.ndarray] | np.ndarray | None, u: Any = None) -> Estimate:
        """Feed the sample ``y`` taken at ``t`` (one step after the last); get the estimate.

        ``y``: ``{sensor: values}`` as for :meth:`observer.filters.ekf.EKFObserver.update`
        (None: a predict-only step, P grows by the spread of the sigma points and Q_d); a
        NaN channel is a missing channel; channels beyond the gate are left out and named
        in the estimate. ``u``: the model's inputs at ``t``.

        Raises
        ------
        MeasurementError
            Malformed ``y`` or a time stamp that is not the next sample's.
        SigmaPointError
            A sigma point's model step failed (names t).
        CovarianceError
            P lost positive definiteness (names t).

        Whatever it raises, the estimate, P and t are left as they were.
        """
        check_time(t, self.t, self.dt)
        sample = check_sample(y, self.sensors, t)
        x_before, p_before = self.filter.x.copy(), self.filter.P.copy()
        try:
            with one_blas_thread():
                if self.set_inputs is not None:
                    self.set_inputs(t, u)
                elif u is not None:
                    raise MeasurementError(f"inputs u given at t = {t:.6f} s, but the observer's model takes none")
                return self._update(t, sample)
        except BaseException:
            self.filter.x, self.filter.P = x_before, p_before
            raise

    def _update(self, t: float, sample: dict[str, np.ndarray]) -> Estimate:
        newton_before = self.counters["newton_iterations"]
        self._predict(t)
        innov, rejected = None, ()
        used = np.empty(0, dtype=int)
        if sample:
            names = tuple(c for g in sample for c in self.sensors[g].info.channels)
            y = np.concatenate([sample[g] for g in sample])
            r_d = la_block_diag(*(self.sensors[g].info.sample_covariance for g in sample))
            outputs = self._outputs(sample, self.filter.sigmas_f, t)
            y_minus, s_full = unscented_transform(outputs, self.filter.Wm, self.filter.Wc, r_d)
            innov, rejected = innovation(y, y_minus, s_full, self.gate, names)
            used = innov.channels[innov.accepted]
        if used.size:
            self._sigma_outputs, self._sigma_index = outputs[:, used], 0
            self.filter.update(y[used], R=r_d[np.ix_(used, used)])
            self.filter.P = 0.5 * (self.filter.P + self.filter.P.T)
            self._check_p(t, "measurement update")
        state = self._mean_state(t)
        dw = self.kinematics.accelerations(state)
        # commit: nothing below can fail
        self.t, self.state, self.dw = t, state, dw
        self.z = state.q[self.kinematics.iz].copy()
        self.w = self.filter.x[self.layout.w].copy()
        self.counters["steps"] += 1
        self.counters["predict_only_steps"] += int(used.size == 0)
        self.counters["rejected_channels"] += sum(r.reason != "non-finite value" for r in rejected)
        iterations = self.counters["newton_iterations"] - newton_before
        notes = ("every channel rejected: predict-only step",) if sample and used.size == 0 else ()
        return Estimate(self.t, self.z.copy(), self.w.copy(), self.filter.P.copy(), iterations, innov,
                        rejected, used.size == 0, notes)
