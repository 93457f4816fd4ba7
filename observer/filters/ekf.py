"""The continuous extended Kalman filter observer on a matrix-R model (paper Sections 3-6).

State ``x = (z, w)`` (:class:`~observer.filters.state_layout.StateLayout`), sensors
``y = h(x) + noise`` of any kind (:mod:`observer.sensors`): with ``Delta = h(x) - y`` the
observer equations, Eq. (13),

    dz/dt = w - K1 Delta,        Mbar dw/dt = Qbar - Mbar K2 Delta

(Eq. (18) of the paper prints ``- Mbar Delta K2`` in the residual; Eqs. (13) and (19) fix
the sign used here), are combined with the trapezoidal rule, Eqs. (14)-(17), into the
position-level system of size n_i, Eq. (19), with the tangent of Eq. (20) in general form
(``C1 = dh/dz``, ``C2 = dh/dw``): :mod:`observer.trapezoidal` gives the equations and
solves them. The paper's sensors are ``h = z``, ``C = [I 0]`` (Eq. 11); a velocity sensor
(a gyro, a wheel speed) has ``C2 != 0``; an acceleration sensor is seen through the
model's own accelerations, ``C = dh/dx`` with ``dzdd/dx`` the lower blocks of A
(:mod:`observer.sensors.measurement`).

A sample is the set of ``{sensor: values}`` present at this instant: sensors absent from
it and NaN channels are simply not used (multirate sensors, dropouts); ``C`` keeps the rows
of the channels used and ``K`` has one column per used channel. The gain
``K = P C^T Xi^{-1}``, with ``Xi = R_d dt`` the intensity of a sensor whose per-sample
covariance is ``R_d``, comes from the Riccati equation (:mod:`observer.filters.riccati`)
with the state matrix A, Eq. (9), by forward differences of f through the kinematics
(default), or as the paper's approximation Eq. (10) (``jacobian="eq10"``), refreshed every
``refresh_every`` steps, its work spread over ``refresh_spread`` updates
(:mod:`observer.filters.refresh_in_parts`); the tangent of Eq. (20) is built from the same blocks.

Deferred work: the part of a refresh due at an update is made after its estimate is out,
by :meth:`EKFObserver.run_deferred` (an online loop calls it once it has passed the
estimate on, in the time left before the next sample), or else at the start of the next
update. Either way the part is computed at the same state and is in place before the next
step, so the estimates are the same to the last bit; only the latency of the update
(sample in, estimate out) differs.

:class:`TwoSizeObserver` is the formulation of the paper's earlier works: the trapezoidal
rule on both sets of Eq. (13), a Newton-Raphson of size 2 n_i. It gives the same
estimates; it exists to show that, and what the reduction to n_i saves.

Inputs: ``update(t, y, u)`` hands ``u`` to the model's ``set_inputs(t, u)`` before the
step (the car's rack and torque, :mod:`observer.car.inputs`); the filter does not look
into it.

Robustness (see :mod:`observer.filters.filter_interface` for what every update guarantees)
------------------------------------------------------------------------------------------
* Innovation: against the model's prediction ``x- = (z-, w-)`` of this instant (the
  prediction of :mod:`~observer.natural.step_prediction`: dw extrapolated for continuous
  measurements, from the linearized model for discrete ones; ``w-`` its trapezoidal
  velocity) with the covariance ``S = C P- C^T + R_d``, ``P- = F P F^T + Q_d`` the
  Lyapunov flow over the step. Channels beyond the gate are left out of this step.
* Correction limit. The trapezoidal rule on ``dz/dt = w - K1 Delta`` multiplies an error
  in z by ``(1 - x/2) / (1 + x/2)`` per step, ``x`` an eigenvalue of ``K C`` times dt: for
  ``x >> 2`` (P large, the sensors precise: a start far from the truth) that is close to
  -1, the error rings from side to side for hundreds of steps while the exact Riccati flow
  has already collapsed P, and the gate then rejects correct samples. So the measurement
  covariance of a step is inflated by ``1 / s``, with the largest ``s <= 1`` for which the
  largest eigenvalue of ``C K`` (those of ``K C`` but zeros) times dt is at most
  ``max_gain_step`` (1: no overshoot), ``|K1 Delta| <= max_correction_rate`` and
  ``|K2 Delta| <= max_correction_acceleration`` at the prediction and, with velocity
  sensors, the spectral radius of ``K1 C2`` at most ``max_velocity_coupling`` (Eq. 16
  solves ``(I - K1 C2) w = ...`` for w: it must stay well conditioned). The state and P then
  take the same, smaller, part of the measurement, so P stays consistent with the error
  that is left.
* Atomic update: the step is computed on copies; a step whose Newton-Raphson fails with
  the measurement is retried as a predict-only step (K = 0, P by the Lyapunov flow) and
  says so; if that fails too, the model is stepped alone in 2, 4 or 8 substeps; only a
  model that cannot step even so raises :class:`~observer.trapezoidal.NewtonError`, and
  then nothing has changed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple

import dataclasses
import warnings

import numpy as np
import scipy.linalg as la

from observer.filters.filter_interface import (
    Estimate, Innovation, InnovationGate, MeasurementError, Rejection, check_time, find_blas_libraries,
    gate_rejections, innovation, one_blas_thread,
)
from observer.filters.coordinate_update_kernel import DONE, coordinate_update, model_step_update
from observer.filters.gated_measurement_kernel import gated_discrete_measurement, gated_measurement
from observer.filters.newton_tolerance import process_noise_acceleration_tol
from observer.filters.riccati import (
    LyapunovTransition, check_covariance, check_positive_semidefinite, kalman_gain, riccati_step,
)
from observer.compiled_trapezoidal import converged_step_result, record_kernel_attempt, step_function
from observer.filters.refresh_in_parts import RefreshInParts
from observer.filters.sample_update_kernel import sample_update
from observer.filters.state_layout import StateLayout
from observer.filters.van_loan_kernel import lyapunov_transition
from observer.natural.compiled.dense_kernels import is_positive_definite
from observer.natural.compiled.kinematics import BlockFactor, CompiledMatrixR, CompiledPathWarning
from observer.natural.compiled.step_kernel import CONTRACTION_LIMIT, linearized_dw_step_from
from observer.integrator import TrapezoidalIntegrator
from observer.natural.matrix_r import KinematicState, MatrixR, PositionProblemError
from observer.natural.step_prediction import (
    LinearizedModel, linearized_dw_step, linearized_model, unexplained_dw_change,
)
from observer.sensors.kinds import CoordinateSensor, coordinate_sensor
from observer.sensors.product_terms import (
    Q, QD, QDD, ProductTable, evaluate_products, has_product_terms, product_table, read_coordinates,
)
from observer.sensors.measurement import (
    MeasurementPoint, Sensor, StackedMeasurement, check_sample, sensor_table, stack_measurement,
)
from observer.trapezoidal import (
    DEFAULT_ACCELERATION_TOL, DISCRETE_OBSERVER_CONTRACTION_FLOOR, OBSERVER_CONTRACTION_FLOOR, Correction,
    NewtonError, Prediction, StepResult, StepStart, extrapolated_dw_step, first_contraction, two_size_step,
)

__all__ = ["EKFObserver", "Estimate", "Linearization", "MeasurementError", "TwoSizeObserver"]

#: what a failed model step raises: Newton, the position problem, a singular mass matrix
STEP_FAILURES = (NewtonError, PositionProblemError, np.linalg.LinAlgError)


class Linearization(NamedTuple):
    """The model linearized at one state: the blocks of Eqs. (9)/(20) and the P flow of A."""

    mbar: np.ndarray         # R^T M R
    rkr: np.ndarray          # -dQbar/dz
    rcr: np.ndarray          # -dQbar/dw
    a: np.ndarray            # Eq. (9), 2 n_i square
    transition: LyapunovTransition   # exp(A dt) and Q_d over one step
    linearized: LinearizedModel | None   # what the linearized prediction reads (None: not used)


class _Prior(NamedTuple):
    """What one step starts from: the state at t_n, the model's prediction of t_{n+1} and P-."""

    start: StepStart
    prediction: Prediction
    state: KinematicState | None   # kinematics at the prediction (z-, w-); None: no solution
    p_minus: np.ndarray      # F P F^T + Q_d


def _spectral_radius(m: np.ndarray, limit: float = 0.0) -> float:
    """``max |eig(m)|``, or its largest-row-sum bound where that bound is within ``limit``.

    Callers compare the radius with ``limit`` only: a bound within it decides as the
    radius would, and costs no eigenvalue problem (0.1 ms at 14 x 14).
    """
    bound = float(np.max(np.sum(np.abs(m), axis=1))) if m.size else 0.0
    if bound <= limit or bound == 0.0:
        return bound
    return min(bound, float(np.max(np.abs(np.linalg.eigvals(m)))))


@dataclass
class EKFObserver:
    """Continuous EKF observer at position level, size n_i (Eq. 19).

    Parameters
    ----------
    kinematics
        Matrix-R solvers of the model.
    z0, w0
        Initial estimate of the independent positions and velocities.
    dt
        Fixed time step (the filter's; a sensor may sample less often).
    theta, xi, p0
        Process covariance (2n_i square), the paper's measurement intensity (n_i square)
        and initial covariance (2n_i square). ``xi`` describes the paper's sensors,
        ``h = z`` (the channels ``names``); give ``xi=None`` and ``sensors`` instead for
        any others. Theta and P0 may be positive semi-definite (a zero variance: that part
        is known exactly, the Riccati flow keeps it so); Xi must be positive definite.
    t0
        Time of the initial estimate; each :meth:`update` must be one ``dt`` later.
    acceleration_tol, max_iter
        Newton-Raphson tolerance on the leftover in the accelerations (see
        :func:`observer.trapezoidal.position_tolerance`) and iteration limit per try.
        None (default): for continuous measurements a thousandth of the acceleration
        Theta's velocity block admits per step, at least the model's 1e-4
        (:mod:`observer.filters.newton_tolerance`; 9.5e-3 on the car); for discrete ones the
        model's 1e-4 (on the esc set 9.5e-3 made the roll error larger on each of 5 seeds).
        The limit is a cap, not a cost: a step converges in 1-3 iterations, but after a
        jump in the sensors at standstill (a 1 mrad yaw outlier) the tires sit on the
        friction ellipse's kink, where the refreshed tangent makes Newton cycle and only
        the stale one converges, linearly, in about 17 iterations; from a start 1 m/s too
        fast, 5 cm high and 2 deg of roll off, one step of the first few needed more
        than 30.
    fd_step
        Step of the forward differences of the applied forces (``jacobian="eq10"``).
    jacobian
        ``"finite-difference"`` (A = df/dx, default) or ``"eq10"`` (the paper's Eq. 10).
    refresh_every
        Steps between linearizations (A, its Lyapunov transition, the tangent); a step
        whose Newton-Raphson stalls refreshes at once. On the car's first 2 s, 20 instead of
        10 costs 10 % more Newton iterations and 12 % less CPU, and moves the estimate by
        less than 1e-4 m from one linearized at every step.
        None (default): 60 for continuous measurements, 20 for discrete ones (whose
        samples read A through their C, see ``refresh_spread``). The paper's observer on
        the whole default maneuver (paired one-off runs, one update of each in turn): 60
        instead of 20 takes 13 % less CPU per update (40: 10 %; 120: another 5 % less
        than 60) for 1.385 instead of 1.301 Newton iterations per step, and the estimates
        of the two stay within 1.1e-5 (m, rad) of each other.
    refresh_spread
        Updates each periodic refresh is spread over
        (:mod:`observer.filters.refresh_in_parts`): the forward-difference columns of A in
        equal shares over the first ``refresh_spread - 1``, each at its update's state, then
        A and its P flow; the new linearization is used from the step after the last part.
        1: the whole refresh at the refresh step. A refresh costs several updates' work, so
        at one update it is a latency spike; spread, it adds a fraction to each. With
        ``jacobian="eq10"`` the refresh is one part (Eq. 10 has no columns to share out).
        A part that falls on an update that corrected the state with a discrete sample (the
        costly kind) is made at the next update instead, unless the one before was deferred
        already: the two costs do not add up at one update.
        None (default): ``min(15, refresh_every)`` for continuous measurements, one column
        pair per update on the car (on its first 3 s, against 8: p99 latency 0.42 instead of
        0.50 ms, 1.331 instead of 1.326 Newton iterations per step); ``min(4, refresh_every)``
        for discrete ones, whose samples come every few steps and read A through their C
        (an accelerometer's ``dzdd/dx``), so that A's age counts more: on the esc set
        (iso3888, seed 0, one-off runs) the speed's RMS error is 0.071 m/s refreshed at once,
        0.073 spread over 4, 0.076 over 8 and 0.095 over 15.
    gate
        The per-channel chi-square gate on the innovations.
    max_gain_step
        Limit on the largest eigenvalue of ``C K`` times dt (module docstring). In the
        scalar picture an error is multiplied by ``(1 - x/2) / (1 + x/2)`` per step, 1/3 at
        ``x = 1``: it shrinks without overshoot, with a margin for the couplings the
        picture leaves out (at 2, the car's clean start overshot and the gate rejected the
        four suspension channels at the third step). At the settled gain of the car
        ``x`` is about 0.44, so the limit acts only while P is large.
    max_velocity_coupling
        Limit on the spectral radius of ``K1 C2`` (velocity-level sensors, module
        docstring): Eq. (16) with ``C2 != 0`` is ``(I - K1 C2) w = ...``, and as the
        eigenvalues of ``K1 C2`` (which grow as ``1/dt``) approach 1 the velocities stop
        being a function of the positions and the position-level Newton-Raphson stalls
        (measured on the car with gyro and wheel speeds: ``cond(I - K1 C2) = 1.3e4`` at a
        stall). At most 0.5 keeps ``I - K1 C2`` within a factor 3 of the identity.
    max_correction_rate, max_correction_acceleration
        Limits on ``|K1 Delta|`` (z units per second) and ``|K2 Delta|`` (per second
        squared) at the prediction (module docstring); no limit by default, since they
        are in the model's units (:func:`observer.car.simulate.car_observer` sets the car's).
    measurement
        ``"continuous"`` (default): the paper's continuous filter, the sample's correction
        inside the trapezoidal step (Eqs. 13-20). ``"discrete"``: the model's step, then
        the sample as a discrete EKF update (:meth:`_discrete_update`), the usual
        continuous-discrete filter for sensors that sample less often than the model
        steps: a sample every T applied within one step of dt carries all its information
        in a gain of order ``1/dt`` (and, for velocity sensors, ``I - K1 C2`` singular;
        see ``max_velocity_coupling``), which a discrete update does not have.
    names
        Channel names of the paper's sensors (with ``xi``; default ``z[i]``).
    sensors
        The measurement models (:mod:`observer.sensors`), instead of ``xi``.
    biases
        Sensors whose channels carry an estimated constant offset: ``{sensor: (initial
        std, random-walk std per sqrt(s))}``, one value per channel each. Each becomes a
        parameter state ``b`` (:class:`~observer.filters.state_layout.StateLayout`), with
        ``h = h(z, w) + b`` on those channels, ``db/dt = noise`` and P0, Theta extended
        by the two diagonals; ``measurement="discrete"`` only (the continuous step of
        Eq. 19 has no parameter rows).
    prediction
        How Newton's start predicts the change of dw over a step
        (:mod:`observer.natural.step_prediction`): ``"extrapolated"`` from the last two
        steps, or ``"linearized"``, the model linearized with the held A. None (default):
        linearized for discrete measurements, whose updates move the state off the model's
        slow manifold (on the esc set, the maneuver's first 4 s: 1.35 Newton iterations
        per step against 2.18 extrapolated), extrapolated for continuous ones, whose steps
        carry Kalman terms that A does not describe (paper observer: 1.23 against 2.03
        linearized).
    set_inputs
        ``set_inputs(t, u)``: gives the model its inputs at t (called by every update
        with its ``u``, also None); None for a model without inputs. The inputs at
        ``t0`` must be set before the observer is built.
    """

    kinematics: MatrixR
    z0: np.ndarray
    w0: np.ndarray
    dt: float
    theta: np.ndarray
    xi: np.ndarray | None
    p0: np.ndarray
    t0: float = 0.0
    acceleration_tol: float | None = None
    max_iter: int = 60
    fd_step: float = 1e-7
    jacobian: str = "finite-difference"
    refresh_every: int | None = None
    refresh_spread: int | None = None
    gate: InnovationGate = InnovationGate()
    max_correction_rate: float = np.inf
    max_correction_acceleration: float = np.inf
    max_gain_step: float = 1.0
    max_velocity_coupling: float = 0.5
    measurement: str = "continuous"
    names: Sequence[str] | None = None
    sensors: Sequence[Sensor] | Mapping[str, Sensor] | None = None
    prediction: str | None = None
    set_inputs: Callable[[float, Any], None] | None = None
    biases: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None
    #: whether an update of coordinate sensors on the compiled path may be made in one call
    #: (:meth:`_coordinate_update`, which makes this class's step)
    _one_call_update: ClassVar[bool] = True
    counters: dict[str, int] = field(default_factory=lambda: {
        "steps": 0, "newton_iterations": 0, "residual_evaluations": 0, "tangent_evaluations": 0,
        "predict_only_steps": 0, "rejected_channels": 0, "newton_failures": 0, "limited_corrections": 0,
        "substepped_predictions": 0})

    def __post_init__(self) -> None:
        ni = self.kinematics.n_independent
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"time step dt = {self.dt!r} must be positive")
        if self.jacobian not in ("finite-difference", "eq10"):
            raise ValueError(f"jacobian = {self.jacobian!r}: use 'finite-difference' or 'eq10'")
        if self.measurement not in ("continuous", "discrete"):
            raise ValueError(f"measurement = {self.measurement!r}: use 'continuous' or 'discrete'")
        if self.prediction is None:
            self.prediction = "linearized" if self.measurement == "discrete" else "extrapolated"
        if self.prediction not in ("extrapolated", "linearized"):
            raise ValueError(f"prediction = {self.prediction!r}: use 'extrapolated' or 'linearized'")
        if self.refresh_every is None:
            self.refresh_every = 60 if self.measurement == "continuous" else 20
        if self.refresh_every < 1:
            raise ValueError(f"refresh_every = {self.refresh_every!r} must be at least 1")
        if self.refresh_spread is None:
            self.refresh_spread = min(15 if self.measurement == "continuous" else 4, self.refresh_every)
        if not (1 <= self.refresh_spread <= self.refresh_every):
            raise ValueError(f"refresh_spread = {self.refresh_spread!r} must be between 1 and "
                             f"refresh_every = {self.refresh_every!r} (a refresh ends before the next begins)")
        if self.acceleration_tol is not None and not (np.isfinite(self.acceleration_tol)
                                                      and self.acceleration_tol > 0.0):
            raise ValueError(f"acceleration_tol = {self.acceleration_tol!r} must be positive")
        for name in ("max_correction_rate", "max_correction_acceleration"):
            value = getattr(self, name)
            if not (value > 0.0):      # inf: no limit
                raise ValueError(f"{name} = {value!r} must be positive (inf for no limit)")
        self.sensors = _observer_sensors(self.kinematics, self.xi, self.names, self.sensors, self.dt)
        bias_index, bias_p0, bias_theta = _bias_states(self.biases, self.sensors, 2 * ni)
        if bias_index and self.measurement != "discrete":
            raise ValueError("estimated sensor biases need measurement='discrete'")
        self.layout = StateLayout(ni, len(bias_index))
        self._bias_index = bias_index
        self.theta = la.block_diag(check_covariance("Theta", self.theta, 2 * ni, semidefinite=True), bias_theta)
        self.p = la.block_diag(check_covariance("P0", self.p0, 2 * ni, semidefinite=True), bias_p0)
        if self.acceleration_tol is None:      # from Theta where a sample corrects every step
            self.acceleration_tol = (process_noise_acceleration_tol(np.diag(self.theta)[self.layout.w], self.dt)
                                     if self.measurement == "continuous" else DEFAULT_ACCELERATION_TOL)
        self.b = np.zeros(len(bias_index))
        self._needs_accelerations = any(s.level >= 2 for s in self.sensors.values())
        q0 = self.kinematics.system.coordinates.initial_vector()
        self.t = self.t0
        self.state = self.kinematics.kinematics(q0, np.asarray(self.z0, float), np.asarray(self.w0, float), self.t0)
        self.z = self.state.q[self.kinematics.iz].copy()
        self.w = np.asarray(self.w0, dtype=float).copy()
        self.dw = self.kinematics.accelerations(self.state)
        self.zd = self.w.copy()
        self._last_step: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None   # (z, w, dw) one step back
        self._no_last_step = (np.zeros(ni),) * 3      # its placeholder in the compiled call
        self._newton_rate: float | None = None   # the last contraction Newton observed (first_theta of the next)
        self._refresh: RefreshInParts | None = None      # a periodic refresh under way
        self._part_deferred = False       # the last update's refresh part went to this one
        self._deferred_part: KinematicState | None = None    # the state of the part run_deferred makes
        self._blocks = self._linearization(self.state)
        self._coordinates = _coordinate_sensors(self.sensors) if (
            self._one_call_update and isinstance(self.kinematics, CompiledMatrixR) and self.measurement == "continuous"
            and not bias_index) else None
        self._coordinate_stacks: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, tuple[str, ...]]] = {}
        # the general sensors' compiled form, where the general path is the usual one (the
        # coordinate sensors of the one-call update need none, and their observer does not compile it)
        self._product_tables = _product_tables(self.kinematics, self.sensors) if self._coordinates is None else None
        self._sample_forms: dict[tuple[str, ...], tuple | None] = {}     # _sample_form's, by the sensors present
        find_blas_libraries()      # now, not in the first update (which took 3 ms more than the others)
        if isinstance(self.kinematics, CompiledMatrixR):     # compile (or load) the kernels now, not in an update
            is_positive_definite(np.ascontiguousarray(self.p))
            if any(sensor.level >= 1 for sensor in self.sensors.values()):
                self.kinematics.warm_up_sensitivities(self.state)
            self._gated_measurement(StackedMeasurement((), np.zeros(0), np.zeros(0), np.zeros((0, ni)), None,
                                                       np.zeros((0, 0)), ()), self._prior(self.t + self.dt, False))
            if self._coordinates is not None:     # a sample with every channel missing: it only compiles
                name = next(iter(self._coordinates))
                self._coordinate_update(self.t, {name: np.full(self._coordinates[name][0].size, np.nan)})
            if self.measurement == "discrete" and self._one_call_update:    # the kernel alone: no bookkeeping
                b, c = self._blocks, np.ascontiguousarray
                model_step_update(*self._kernel_start(self.t), c(self.p), c(b.transition.f), c(b.transition.q_d),
                                  c(b.rkr), c(b.rcr), *self._kernel_newton(), self.prediction == "linearized",
                                  *self._linearized_prediction_arguments())
            if self._product_tables is not None:     # the sensors' compiled form
                table, s = self._products_of(dict.fromkeys(self.sensors)), self.state
                evaluate_products(*table[:7], table.channels, s.q, s.qd, np.zeros_like(s.q))
            if self.measurement == "discrete":
                gated_discrete_measurement(np.ascontiguousarray(self.p), np.zeros(0), np.zeros(0),
                                           np.zeros((0, self.layout.size)), np.zeros((0, 0)), np.inf)
                if self._one_call_update:      # a sample with every channel missing: it only compiles
                    start = StepResult(self.t, self.state, self.z, self.w, self.w, self.dw, 0, 0, 0, self._blocks,
                                       False)
                    self._one_call_sample(self.t, start, self.p, {name: np.full(sensor.info.size, np.nan)
                                                                  for name, sensor in self.sensors.items()})

    # ------------------------------------------------------------------ model pieces
    def _linearization(self, state: KinematicState) -> Linearization:
        """``Mbar``, ``-dQbar/dz``, ``-dQbar/dw`` (as ``R^T K R``, ``R^T C R``), A and its P flow.

        ``jacobian="eq10"``: the paper's Eq. (10) with K R and C R from the applied forces
        alone. It misses the geometric stiffness ``(dR/dz)^T (Q - M c)`` of forces carried
        by the constraints (a pendulum's gravity has K = 0), so it is not the Jacobian of f
        even at rest. ``"finite-difference"`` (default): A = df/dx by forward differences
        of ``f = (w, Mbar^{-1} Qbar)`` through the kinematics, one evaluation per state.
        """
        self.counters["tangent_evaluations"] += 1
        if self.jacobian == "eq10":
            mbar, rkr, rcr = self.kinematics.projected_stiffness_damping(state, self.fd_step)
            return self._assembled(mbar, -la.solve(mbar, rkr, assume_a="pos"), -la.solve(mbar, rcr, assume_a="pos"))
        return self._assembled(*self._jacobian_of_f(state))

    def _assembled(self, mbar: np.ndarray, dz: np.ndarray, dw: np.ndarray) -> Linearization:
        """Eq. (9), ``A = [[0, I], [dzdd/dz, dzdd/dw]]``, the tangent's ``-dQbar/dz = -Mbar dzdd/dz``
        and ``-dQbar/dw = -Mbar dzdd/dw``, and the P flow of A over a step."""
        lay = self.layout
        a = np.zeros((lay.size, lay.size))
        a[lay.z, lay.w] = np.eye(lay.n_z)
        a[lay.w, lay.z] = dz
        a[lay.w, lay.w] = dw
        if isinstance(self.kinematics, CompiledMatrixR):    # the pair (F, Q_d) by doubling, compiled
            transition = LyapunovTransition(*lyapunov_transition(a, np.ascontiguousarray(self.theta), self.dt))
        else:
            transition = LyapunovTransition.of(a, self.theta, self.dt)
        linearized = linearized_model(dz, dw, self.dt) if self.prediction == "linearized" else None
        return Linearization(mbar, -mbar @ dz, -mbar @ dw, a, transition, linearized)

    def _jacobian_of_f(self, state: KinematicState, columns: tuple[int, int] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Mbar`` and the columns ``columns = (j0, j1)`` (default all) of ``dzdd/dz`` and
        ``dzdd/dw`` by forward differences.

        A z-column moves the configuration along R, ``q + eps R e_j`` (consistent to
        O(eps^2), no position problem); a w-column keeps q, R and the factorization and
        redoes only the velocity and acceleration terms.
        """
        k = self.kinematics
        ni = k.n_independent
        j0, j1 = (0, ni) if columns is None else columns
        eps = 1e-6   # ~sqrt(machine eps) of O(1) coordinates: no position solve's tolerance in f now
        if isinstance(k, CompiledMatrixR):     # the same differences in one compiled call
            return k.jacobian_of_accelerations(state, eps, (j0, j1))
        w = state.qd[k.iz]
        mbar, _ = k.projected(state)
        dw0 = k.accelerations(state)
        dz, dwv = np.empty((ni, j1 - j0)), np.empty((ni, j1 - j0))
        for j in range(j0, j1):
            moved = k.at_configuration(state.q + eps * state.r[:, j], w, state.t)
            dz[:, j - j0] = (k.accelerations(moved) - dw0) / eps
            e = np.zeros(ni)
            e[j] = eps
            dwv[:, j - j0] = (k.accelerations(k.with_velocity(state, w + e)) - dw0) / eps
        return mbar, dz, dwv

    def _refresh_part(self, state: KinematicState) -> None:
        """The next part of the periodic refresh under way, at ``state`` (``refresh_spread``);
        the last part puts the new linearization in place."""
        work = self._refresh
        if self.jacobian == "eq10":
            self._blocks, self._refresh = self._linearization(state), None
            return
        last = work.last
        mbar, dz, dw = self._jacobian_of_f(state, work.columns)
        work.store(dz, dw)
        if last:
            self.counters["tangent_evaluations"] += 1
            self._blocks, self._refresh = self._assembled(mbar, work.dz, work.dw), None

    # ------------------------------------------------------------------ online API
    def update(self, t: float, y: Mapping[str, np.ndarray] | np.ndarray | None, u: Any = None) -> Estimate:
        """Feed the sample ``y`` taken at ``t`` (one step after the last); get the estimate.

        ``y``: ``{sensor: values}`` for the sensors that sampled at ``t`` (an array where
        the observer has one sensor); None or ``{}`` makes a predict-only step (the model
        runs on with K = 0 and P grows by the Lyapunov flow alone); a NaN channel is a
        missing channel. ``u``: the model's inputs at ``t`` (``set_inputs``). See the
        module docstring for the gate, the correction limit and the retry.

        Raises
        ------
        MeasurementError
            An unknown sensor, a value of the wrong size, a time off the grid (nothing changes).
        NewtonError
            The model cannot step even without the measurement (nothing changes).
        """
        check_time(t, self.t, self.dt)
        sample = check_sample(y, self.sensors, t)
        with one_blas_thread():
            if self._deferred_part is not None:    # not made since the last update: made now, before the step
                self._make_deferred_part()
            if self.set_inputs is not None:
                self.set_inputs(t, u)
            elif u is not None:
                raise MeasurementError(f"inputs u given at t = {t:.6f} s, but the observer's model takes none")
            return self._update(t, sample)

    def run_deferred(self) -> bool:
        """Make the work the last update left for after its estimate, if any: the part of the
        periodic refresh of the linearization due at that estimate (``refresh_spread``).

        An online loop calls this once it has passed the estimate on, in the time before the
        next sample, so that the latency of an update (sample in, estimate out) leaves the
        refresh out. Where it is not called, :meth:`update` makes the part first: the part
        is computed at the same state and is in place before the next step either way, so
        the estimates do not depend on it. Returns whether there was work to make.
        """
        if self._deferred_part is None:
            return False
        with one_blas_thread():
            self._make_deferred_part()
        return True

    def _make_deferred_part(self) -> None:
        state, self._deferred_part = self._deferred_part, None
        self._refresh_part(state)

    def _update(self, t: float, sample: dict[str, np.ndarray]) -> Estimate:
        if self.measurement == "discrete":
            return self._discrete_update(t, sample)
        if sample and self._coordinates is not None:
            estimate = self._coordinate_update(t, sample)
            if estimate is not None:
                return estimate
        prior = self._prior(t)
        notes: list[str] = []
        innov, rejected, stacked = None, (), None
        used = np.empty(0, dtype=int)
        if sample and prior.state is None:
            notes.append("the prediction has no kinematic solution: the sample was not used")
        elif sample:
            stacked = self._stack(sample, prior)
            if isinstance(self.kinematics, CompiledMatrixR):    # the same steps in one compiled call
                innov, rejected, used, measured = self._gated_measurement(stacked, prior)
            else:
                c_all = self._c(stacked)
                s_full = c_all @ prior.p_minus @ c_all.T + stacked.sample_covariance
                innov, rejected = innovation(stacked.y, stacked.h, s_full, self.gate, stacked.names)
                used = innov.channels[innov.accepted]
                measured = None
        scale, step = 1.0, None
        if used.size:
            meas = stacked.rows(used)
            lay = self.layout
            if measured is None:
                p_new, gain, scale = self._measurement(meas, prior)
                d0 = self._d0(meas, prior)
            else:
                p_new, gain, scale, d0 = measured
            correction = Correction(gain[lay.z], gain[lay.w], meas.c1, meas.c2, d0)
            try:
                step = self._step_impl(t, correction, prior)
            except STEP_FAILURES as exc:
                notes.append(f"Newton-Raphson failed with the measurement ({exc}); "
                             "the step was made again without it (predict-only)")
                self.counters["newton_failures"] += 1
        if step is None:
            used, p_new, scale = np.empty(0, dtype=int), prior.p_minus, 1.0
            try:
                step = self._step_impl(t, Correction.none(self.layout.n_z), prior)
            except STEP_FAILURES as exc:
                step, substeps = self._substepped_prediction(t, exc)
                notes.append(f"the predict-only step failed too ({exc}); it was made in {substeps} substeps")
        predict_only = used.size == 0
        if predict_only and sample and stacked is not None and not notes:
            notes.append("every channel rejected: predict-only step")
        if scale < 1.0:
            notes.append(f"correction limited: measurement covariance inflated by {1.0 / scale:.3g}")
        self._commit(t, step, p_new)
        self.counters["predict_only_steps"] += int(predict_only)
        self.counters["rejected_channels"] += sum(r.reason != "non-finite value" for r in rejected)
        self.counters["limited_corrections"] += int(scale < 1.0)
        return Estimate(self.t, self.z.copy(), self.w.copy(), self.p.copy(), step.iterations, innov,
                        rejected, predict_only, tuple(notes), scale)

    def _discrete_update(self, t: float, sample: dict[str, np.ndarray]) -> Estimate:
        """``measurement="discrete"``: the model's step, then the sample as a discrete update.

        ``x- `` is the model's own step from the estimate (Eqs. 14-20, no Kalman terms),
        ``P- = F P F^T + Q_d`` (the Lyapunov flow); with ``C = [C1 C2]`` at ``x-``::

            S = C P- C^T + R_d,   K = P- C^T S^{-1},   x = x- + K (y - h(x-)),
            P = (I - K C) P- (I - K C)^T + K R_d K^T                (Joseph form)

        over the channels the gate accepts. The corrected ``(z, w)`` gets its kinematics
        from the position problem seeded at ``x-`` and its accelerations from Eq. (6); if
        that has no solution the sample is dropped (a predict-only step, said in the notes).
        """
        notes: list[str] = []
        one_call = self._model_step_update(t) if self._one_call_update and isinstance(
            self.kinematics, CompiledMatrixR) else None
        p_minus_definite = False      # the kernel's test of P- (a P of the general path is tested in _commit)
        if one_call is not None:
            step, p_minus, p_minus_definite = one_call
        else:
            prior = self._prior(t, kinematics_at_prediction=False)
            p_minus = prior.p_minus
            try:
                step = self._step_impl(t, Correction.none(self.layout.n_z), prior)
            except STEP_FAILURES as exc:
                step, substeps = self._substepped_prediction(t, exc)
                notes.append(f"the model's step failed ({exc}); it was made in {substeps} substeps")
        innov, rejected, used, p_new = None, (), np.empty(0, dtype=int), p_minus
        if sample:
            done = self._one_call_sample(t, step, p_minus, sample) if one_call is not None else None
            if done is None:
                done = self._sample_update(t, step, p_minus, sample, notes)
            step, p_new, innov, rejected, used = done
        predict_only = used.size == 0
        if predict_only and sample and not notes:
            notes.append("every channel rejected: predict-only step")
        self._commit(t, step, p_new, jumped=bool(used.size), p_definite=p_minus_definite and p_new is p_minus)
        self.counters["predict_only_steps"] += int(predict_only)
        self.counters["rejected_channels"] += sum(r.reason != "non-finite value" for r in rejected)
        return Estimate(self.t, self.z.copy(), self.w.copy(), self.p.copy(), step.iterations, innov,
                        rejected, predict_only, tuple(notes), 1.0, self.b.copy())

    def _sample_update(self, t: float, step: StepResult, p_minus: np.ndarray, sample: dict[str, np.ndarray],
                       notes: list[str]) -> tuple[StepResult, np.ndarray, Innovation, tuple[Rejection, ...], np.ndarray]:
        """A discrete update's sample at the model's step (:meth:`_discrete_update`): the
        sensors at ``x-``, the gated Kalman update and the corrected state's kinematics.

        Returns the step (the corrected state's where a channel was used), P, the
        innovation, the rejections and the channels used. A corrected state without a
        kinematic solution drops the sample (said in ``notes``).
        """
        p_new = p_minus
        lay, a = self.layout, step.tangent.a if hasattr(step.tangent, "a") else self._blocks.a
        point = MeasurementPoint(self.kinematics, step.state, step.dw, a[lay.w, lay.z], a[lay.w, lay.w])
        stacked = stack_measurement(self.sensors, sample, point, self._products_of(sample))
        stacked = dataclasses.replace(stacked, h=stacked.h + self._bias_of(stacked))
        c_all = self._c(stacked)
        if isinstance(self.kinematics, CompiledMatrixR):    # the same steps in one compiled call
            innov, rejected, used, dx, p_upd = self._gated_discrete_measurement(stacked, c_all, p_minus)
        else:
            s_full = c_all @ p_minus @ c_all.T + stacked.sample_covariance
            innov, rejected = innovation(stacked.y, stacked.h, s_full, self.gate, stacked.names)
            used = innov.channels[innov.accepted]
            if used.size:
                meas = stacked.rows(used)
                c = self._c(meas)
                s_used = c @ p_minus @ c.T + meas.sample_covariance
                gain = la.solve(s_used, c @ p_minus, assume_a="pos").T
                dx = gain @ (meas.y - meas.h)
                ikc = np.eye(self.layout.size) - gain @ c
                p_upd = ikc @ p_minus @ ikc.T + gain @ meas.sample_covariance @ gain.T
        if used.size:
            z, w = step.z + dx[self.layout.z], step.w + dx[self.layout.w]
            b_new = self.b + dx[self.layout.parameters]
            try:
                s = step.state      # the position problem starts at x- moved onto the corrected z along R
                state = self.kinematics.kinematics(s.q + s.r @ (z - step.z), z, w, t)
                dw = self.kinematics.accelerations(state)
                if not (np.all(np.isfinite(state.q)) and np.all(np.isfinite(dw))):
                    raise NewtonError(f"non-finite corrected state at t = {t:.6f} s")
            except STEP_FAILURES as exc:
                notes.append(f"the corrected state has no kinematic solution ({exc}): the sample was dropped")
                self.counters["newton_failures"] += 1
                used = np.empty(0, dtype=int)
            else:
                step = StepResult(t, state, state.q[self.kinematics.iz], w, w, dw, step.iterations,
                                  step.residual_evaluations, step.factorizations, step.tangent, step.refreshed)
                p_new = 0.5 * (p_upd + p_upd.T)
                self.b = b_new      # committed with the rest below (nothing after this can fail)
        return step, p_new, innov, rejected, used

    def _one_call_sample(self, t: float, step: StepResult, p_minus: np.ndarray, sample: dict[str, np.ndarray]
                         ) -> tuple[StepResult, np.ndarray, Innovation, tuple[Rejection, ...], np.ndarray] | None:
        """:meth:`_sample_update` in one compiled call
        (:func:`~observer.filters.sample_update_kernel.sample_update`), with the bookkeeping
        of the general path; None where the general path must make it (a sensor without a
        product table, or anything but the usual update: nothing has changed then).
        """
        form = self._sample_form(tuple(sample))
        if form is None:
            return None
        table, level, read, blocks, rows, bias_col, r_d, names = form
        k, s, lay = self.kinematics, step.state, self.layout
        drive, rate, acc, inputs = k._inputs_at(t)
        have_last = isinstance(k._last_factor, BlockFactor)
        last = k._last_factor if have_last else k._no_factor
        a = step.tangent.a if hasattr(step.tangent, "a") else self._blocks.a
        y = _sample_vector(sample)
        bound = self.gate.sigmas if self.gate.enabled else np.inf
        c = np.ascontiguousarray
        f = s.factor
        (status, present, nu, s_cov, standardized, accepted, nis, used, dx, p_new,
         iterations, factorizations, q, qd, c_q, r, lu, piv, lower, dw) = sample_update(
            k.compiled, drive, rate, acc, inputs, s.q, s.qd, s.c, s.r, f.lu, f.piv, f.lower,
            c(step.z, dtype=float), c(step.w, dtype=float), c(step.dw, dtype=float),
            c(a[lay.w, lay.z]), c(a[lay.w, lay.w]), *table[:7], table.channels, level, *read, blocks, rows, bias_col, self.b,
            lay.parameters.start, y, r_d, c(p_minus), bound, last.lu, last.piv, last.lower, have_last,
            k.tol, k.max_iter)
        if status != DONE:
            return None
        innov = Innovation(present, nu, s_cov, standardized, accepted, float(nis), names)
        if not used.size:
            return step, p_minus, innov, gate_rejections(innov, bound), used
        # the bookkeeping of the corrected state's kinematics (CompiledMatrixR.kinematics)
        k.counters["position_solves"] += 1
        k.counters["factorizations"] += int(factorizations)
        k.counters["position_iterations"] += int(iterations)
        factor = BlockFactor(k.compiled, lu, piv, lower)
        k._last_factor = factor
        w = step.w + dx[lay.w]
        step = StepResult(t, KinematicState(t, q, qd, c_q, r, int(iterations), factor), q[k.iz], w, w, dw,
                          step.iterations, step.residual_evaluations, step.factorizations, step.tangent,
                          step.refreshed)
        self.b = self.b + dx[lay.parameters]     # committed with the rest (nothing after this can fail)
        return step, p_new, innov, _rejections(innov, used, bound), used

    def _sample_form(self, present: tuple[str, ...]) -> tuple | None:
        """The arguments of :func:`~observer.filters.sample_update_kernel.sample_update` that
        depend only on which sensors sampled: the product table, the highest level, the
        coordinates the partials in q, qd and qdd read, the leading blocks of Phi_d that hold the coordinates the sensors read in qd and qdd and
        their rows, each channel's offset column (-1: none), the per-sample covariance and
        the channel names; None where a sensor has no product table. Built once per combination."""
        if present not in self._sample_forms:
            table = self._products_of(dict.fromkeys(present))
            form = None
            if table is not None:
                sensors = [self.sensors[name] for name in present]
                names = tuple(channel for sensor in sensors for channel in sensor.info.channels)
                bias_col = np.array([self._bias_index.get(name, -1) for name in names], dtype=np.int64)
                r_d = np.ascontiguousarray(la.block_diag(*[sensor.info.sample_covariance for sensor in sensors]))
                read = tuple(read_coordinates(table, (level,)) for level in (Q, QD, QDD))
                blocks, rows = self.kinematics.leading_blocks(np.concatenate(read[1:]))
                form = (table, max(sensor.level for sensor in sensors), read, blocks, rows, bias_col, r_d, names)
            self._sample_forms[present] = form
        return self._sample_forms[present]

    # ------------------------------------------------------------------ one step
    def _prior(self, t: float, kinematics_at_prediction: bool = True) -> _Prior:
        """The model's prediction of ``t`` from the current estimate, its kinematics and P-."""
        start = StepStart(self.t, self.state, self.z, self.zd, self.w, self.dw, self._dw_step())
        pred = start.predict(self.dt, self.kinematics.iz)
        state = None          # None: no sensor can be read there; the step itself says more
        if kinematics_at_prediction:
            try:
                state = self.kinematics.kinematics(pred.q_guess, pred.z, pred.w, t)
            except STEP_FAILURES:
                pass
        return _Prior(start, pred, state, self._blocks.transition.apply(self.p))

    def _stack(self, sample: dict[str, np.ndarray], prior: _Prior) -> StackedMeasurement:
        """The sensors of the sample evaluated at the prediction: y, h(x-), C1, C2, R_d."""
        a = self._blocks.a
        lay = self.layout
        zdd = self.kinematics.accelerations(prior.state) if self._needs_accelerations else None
        point = MeasurementPoint(self.kinematics, prior.state, zdd, a[lay.w, lay.z], a[lay.w, lay.w])
        return stack_measurement(self.sensors, sample, point, self._products_of(sample))

    def _products_of(self, sample: Mapping[str, np.ndarray]) -> ProductTable | None:
        """The product table of the sample's sensors (compiled path; None: the sensors' own
        methods), built once per combination."""
        if self._product_tables is None or not sample:
            return None
        present = tuple(sample)
        table = self._product_tables.get(present)
        if table is None:
            table = self._product_tables[present] = product_table(self.sensors, present)
        return table

    def _c(self, meas: StackedMeasurement) -> np.ndarray:
        """``C = [C1 C2 C_b]`` (m x state size; ``C_b`` picks the bias of a channel that has one)."""
        c = np.zeros((meas.size, self.layout.size))
        c[:, self.layout.z] = meas.c1
        if meas.c2 is not None:
            c[:, self.layout.w] = meas.c2
        for row, name in enumerate(meas.names):
            col = self._bias_index.get(name)
            if col is not None:
                c[row, col] = 1.0
        return c

    def _bias_of(self, meas: StackedMeasurement) -> np.ndarray:
        """The estimated offset of each channel of ``meas`` (0 where none is estimated)."""
        first = self.layout.parameters.start
        return np.array([self.b[self._bias_index[name] - first] if name in self._bias_index else 0.0
                         for name in meas.names])

    @staticmethod
    def _d0(meas: StackedMeasurement, prior: _Prior) -> np.ndarray:
        """``d0 = h(x-) - C1 z- - C2 w- - y`` (:class:`~observer.trapezoidal.Correction`)."""
        d0 = meas.h - meas.c1 @ prior.prediction.z - meas.y
        return d0 if meas.c2 is None else d0 - meas.c2 @ prior.prediction.w

    def _coordinate_update(self, t: float, sample: dict[str, np.ndarray]) -> Estimate | None:
        """The usual update of coordinate sensors in one compiled call
        (:func:`~observer.filters.coordinate_update_kernel.coordinate_update`), with the
        bookkeeping of the general path; None where the general path must make it (nothing
        has changed then).
        """
        k, blocks = self.kinematics, self._blocks
        index, r_d, names = self._coordinate_stack(tuple(sample))
        y = _sample_vector(sample)
        bound = self.gate.sigmas if self.gate.enabled else np.inf
        c = np.ascontiguousarray
        status, prior_counts, innovation_arrays, used, p_new, scale, out, p_definite = coordinate_update(
            *self._kernel_start(t), index, y, r_d, c(self.p), c(blocks.transition.f), c(blocks.transition.q_d),
            c(blocks.rkr), c(blocks.rcr), bound, self.max_gain_step, self.max_correction_rate,
            self.max_correction_acceleration, self.max_velocity_coupling, *self._kernel_newton())
        if status != DONE:
            return None
        # the bookkeeping of the general path: the prediction's kinematics, then the step
        position_iterations, factorizations = prior_counts.tolist()
        k.counters["position_solves"] += 1
        k.counters["position_iterations"] += position_iterations
        k.counters["factorizations"] += factorizations
        record_kernel_attempt(k, out)      # the kinematics' last factorization: the prediction's or a later trial's
        step = converged_step_result(k, t, out, blocks, False, int(out[1][5]), out[1])
        self.counters["residual_evaluations"] += step.residual_evaluations
        present, nu, s_cov, standardized, accepted, nis = innovation_arrays
        innov = Innovation(present, nu, s_cov, standardized, accepted, float(nis), names)
        rejected = _rejections(innov, used, bound)
        notes = (f"correction limited: measurement covariance inflated by {1.0 / scale:.3g}",) if scale < 1.0 else ()
        self._commit(t, step, p_new, p_definite=p_definite)
        self.counters["rejected_channels"] += sum(r.reason != "non-finite value" for r in rejected)
        self.counters["limited_corrections"] += int(scale < 1.0)
        return Estimate(self.t, self.z.copy(), self.w.copy(), self.p.copy(), step.iterations, innov,
                        rejected, False, notes, float(scale))

    def _gated_discrete_measurement(self, stacked: StackedMeasurement, c_all: np.ndarray, p_minus: np.ndarray
                                    ) -> tuple[Innovation, tuple[Rejection, ...], np.ndarray, np.ndarray, np.ndarray]:
        """The discrete update's innovation, gate and Kalman update in one compiled call
        (:func:`~observer.filters.gated_measurement_kernel.gated_discrete_measurement`).

        Returns the innovation, the rejections, the channels used, ``dx`` and the Joseph-form P.
        """
        bound = self.gate.sigmas if self.gate.enabled else np.inf
        c = np.ascontiguousarray
        (present, nu, s, standardized, accepted, nis, used, _, dx, p_upd, ok) = gated_discrete_measurement(
            c(p_minus), c(stacked.y, dtype=float), c(stacked.h, dtype=float), c(c_all),
            c(stacked.sample_covariance, dtype=float), bound)
        if not ok:
            raise np.linalg.LinAlgError("the innovation covariance of the used channels is not positive definite")
        innov = Innovation(present, nu, s, standardized, accepted, float(nis), stacked.names)
        return innov, _rejections(innov, used, bound), used, dx, p_upd

    def _model_step_update(self, t: float) -> tuple[StepResult, np.ndarray, bool] | None:
        """The model's step from the estimate and ``P-`` in one compiled call
        (:func:`~observer.filters.coordinate_update_kernel.model_step_update`), with the
        bookkeeping of the general path, and whether ``P-`` is positive definite (the
        kernel's test); None where Newton did not converge (the general path then makes the
        step, with its retries, from the unchanged state).
        """
        k, blocks = self.kinematics, self._blocks
        c = np.ascontiguousarray
        linearized = self.prediction == "linearized"
        status, p_minus, out, p_definite = model_step_update(
            *self._kernel_start(t, dw_step=not linearized), c(self.p), c(blocks.transition.f),
            c(blocks.transition.q_d), c(blocks.rkr), c(blocks.rcr), *self._kernel_newton(), linearized,
            *self._linearized_prediction_arguments())
        if status != DONE:
            return None
        record_kernel_attempt(k, out)
        step = converged_step_result(k, t, out, blocks, False, int(out[1][5]), out[1])
        self.counters["residual_evaluations"] += step.residual_evaluations
        return step, p_minus, bool(p_definite)

    def _kernel_start(self, t: float, dw_step: bool = True) -> tuple:
        """The first arguments of the one-call kernels: the system, the inputs at ``t``, the
        step's start (the estimate) with ``dw_step`` (:meth:`_dw_step`; zeros if not
        ``dw_step``: a kernel that makes it itself) and the kinematics' last factorization."""
        k, s = self.kinematics, self.state
        drive, rate, acc, inputs = k._inputs_at(t)
        have_last = isinstance(k._last_factor, BlockFactor)
        last = k._last_factor if have_last else k._no_factor
        dw_step = self._dw_step() if dw_step else None
        c = np.ascontiguousarray
        return (k.compiled, float(t), float(self.dt), drive, rate, acc, inputs, s.q, s.qd, s.c, s.r,
                c(self.z, dtype=float), c(self.zd, dtype=float), c(self.w, dtype=float), c(self.dw, dtype=float),
                np.zeros(self.layout.n_z) if dw_step is None else c(dw_step, dtype=float),
                last.lu, last.piv, last.lower, have_last)

    def _dw_step(self) -> np.ndarray | None:
        """The change of dw predicted over the next step (:mod:`observer.natural.step_prediction`).

        ``prediction="extrapolated"``: from the last two steps. ``"linearized"``: from the
        model linearized with the held A, and the drift ``b`` over the last step with the same
        A where no update moved the state since (else ``b = 0``).
        """
        if self.prediction == "extrapolated":
            return extrapolated_dw_step(self.dw, None if self._last_step is None else self._last_step[2])
        model = self._blocks.linearized
        last = self._last_step
        if isinstance(self.kinematics, CompiledMatrixR):   # the same functions compiled: one call
            no = self._no_last_step if last is None else last
            return linearized_dw_step_from(self.z, self.zd, self.w, self.dw, *no, last is not None, self.dt, *model)
        drift = np.zeros(self.layout.n_z) if last is None else unexplained_dw_change(
            *last, self.z, self.w, self.dw, model.a_wz, model.a_ww)
        return linearized_dw_step(self.zd, self.w, self.dw, self.dt, *model, drift)

    def _linearized_prediction_arguments(self) -> tuple:
        """What :func:`~observer.filters.coordinate_update_kernel.model_step_update` reads to
        make the linearized ``dw_step`` itself (:meth:`_dw_step`, in one call with the step):
        the last step ``z, w, dw`` and whether there is one, and ``A_wz, A_ww, J^{-1}``
        (placeholders where the prediction is extrapolated)."""
        last = self._last_step
        model = self._blocks.linearized
        if model is None:
            zeros = np.zeros((self.layout.n_z, self.layout.n_z))
            model = (zeros, zeros, zeros)
        return (*(self._no_last_step if last is None else last), last is not None, *model)

    @property
    def _contraction_floor(self) -> float:
        """The floor of :func:`~observer.trapezoidal.first_contraction` for this observer's
        measurements (:data:`~observer.trapezoidal.OBSERVER_CONTRACTION_FLOOR` where a sample
        corrects every step, :data:`~observer.trapezoidal.DISCRETE_OBSERVER_CONTRACTION_FLOOR`
        for discrete ones)."""
        return OBSERVER_CONTRACTION_FLOOR if self.measurement == "continuous" else DISCRETE_OBSERVER_CONTRACTION_FLOOR

    def _kernel_newton(self) -> tuple:
        """The last arguments of the one-call kernels: the Newton-Raphson's tolerances and limits."""
        k = self.kinematics
        return (float(self.acceleration_tol), int(self.max_iter), CONTRACTION_LIMIT, k.tol, k.max_iter,
                float(first_contraction(self._newton_rate, self._contraction_floor)))

    def _coordinate_stack(self, present: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
        """The coordinate index, per-sample covariance and channel names of the sensors
        ``present`` (in the sample's order), stacked once per combination."""
        stack = self._coordinate_stacks.get(present)
        if stack is None:
            parts = [self._coordinates[name] for name in present]
            index = np.concatenate([p[0] for p in parts])
            r_d = la.block_diag(*[p[1] for p in parts])
            stack = (index, np.ascontiguousarray(r_d), tuple(n for p in parts for n in p[2]))
            self._coordinate_stacks[present] = stack
        return stack

    def _gated_measurement(self, stacked: StackedMeasurement, prior: _Prior) -> tuple[
            Innovation, tuple[Rejection, ...], np.ndarray, tuple[np.ndarray, np.ndarray, float, np.ndarray]]:
        """The innovation, the gate and :meth:`_measurement` with ``d0`` in one compiled call
        (:func:`~observer.filters.gated_measurement_kernel.gated_measurement`, the compiled path).

        Returns the innovation, the rejections, the channels used and ``(P, K, s, d0)`` over them.
        """
        lay, blocks = self.layout, self._blocks
        bound = self.gate.sigmas if self.gate.enabled else np.inf
        use_c2 = stacked.c2 is not None
        pred = prior.prediction
        c = np.ascontiguousarray
        (present, nu, s, standardized, accepted, nis, used, p_new, gain, scale, d0, ok) = gated_measurement(
            c(self.p), c(prior.p_minus), c(blocks.transition.f), c(blocks.transition.q_d), c(stacked.y, dtype=float),
            c(stacked.h, dtype=float), c(stacked.c1, dtype=float), c(stacked.c2 if use_c2 else stacked.c1, dtype=float),
            use_c2, c(stacked.sample_covariance, dtype=float), c(pred.z, dtype=float), c(pred.w, dtype=float), bound,
            self.dt, self.max_gain_step, self.max_correction_rate, self.max_correction_acceleration,
            self.max_velocity_coupling)
        if not ok:
            raise np.linalg.LinAlgError("a covariance of the Riccati step is not positive definite")
        innov = Innovation(present, nu, s, standardized, accepted, float(nis), stacked.names)
        return innov, _rejections(innov, used, bound), used, (p_new, gain, float(scale), d0)

    def _measurement(self, meas: StackedMeasurement, prior: _Prior) -> tuple[np.ndarray, np.ndarray, float]:
        """P at the new instant and the gain for the channels of ``meas``, with the correction limit
        (the reference path; the compiled one makes these steps in :meth:`_gated_measurement`).

        Returns ``P``, ``K = P C^T (Xi / s)^{-1}`` with ``Xi = R_d dt``, and ``s``.
        """
        c = self._c(meas)
        xi = meas.sample_covariance * self.dt
        delta = meas.h - meas.y           # Delta at the prediction
        blocks, lay = self._blocks, self.layout
        scale = 1.0
        for attempt in range(4):   # the gain grows a little as P shrinks less: check again
            p_new = riccati_step(self.p, blocks.a, c, self.theta, xi / scale, self.dt, blocks.transition)
            gain = kalman_gain(p_new, c, xi / scale)
            excess = max(
                # C K has the nonzero eigenvalues of K C, real and non-negative as those of C P C^T Xi^-1
                self.dt * _spectral_radius(c @ gain, self.max_gain_step / self.dt) / self.max_gain_step,
                np.max(np.abs(gain[lay.z] @ delta)) / self.max_correction_rate,
                np.max(np.abs(gain[lay.w] @ delta)) / self.max_correction_acceleration,
                0.0 if meas.c2 is None else
                _spectral_radius(gain[lay.z] @ meas.c2, self.max_velocity_coupling) / self.max_velocity_coupling,
            )
            if excess <= 1.0 + 1e-6 or attempt == 3:   # the scale returned is the one P and K used
                break
            scale /= excess
        return p_new, gain, scale

    def _step_impl(self, t: float, correction: Correction, prior: _Prior) -> StepResult:
        """Solve Eq. (19) for z at ``t`` with the Kalman terms ``correction`` (none: predict-only)."""
        step = step_function(self.kinematics)     # the compiled step on the compiled path
        result = step(self.kinematics, prior.start, t, self.dt, correction, self._blocks, self._linearization,
                      self.acceleration_tol, self.max_iter, prior.prediction, prior.state,
                      step_label=f" (observer step {self.counters['steps'] + 1})",
                      first_theta=first_contraction(self._newton_rate, self._contraction_floor))
        self.counters["residual_evaluations"] += result.residual_evaluations
        return result

    def _substepped_prediction(self, t: float, first_error: Exception) -> tuple[StepResult, int]:
        """The model alone from the current estimate to ``t`` in 2, 4 or 8 trapezoidal substeps.

        The last resort of an update: where even the predict-only step's Newton-Raphson
        fails (the tires on the friction ellipse's kink at standstill, with noisy wheel
        angles), a smaller step brings the prediction and the solution closer together.
        Raises :class:`NewtonError`, naming t and the first failure, if 8 substeps fail too.
        """
        for substeps in (2, 4, 8):
            integ = None
            try:
                integ = TrapezoidalIntegrator(self.kinematics, self.z, self.w, self.dt / substeps, t0=self.t,
                                              acceleration_tol=self.acceleration_tol, max_iter=self.max_iter)
                integ.restart(self.t, self.state, self.w)
                for _ in range(substeps):
                    integ.step()
            except STEP_FAILURES:
                continue
            finally:
                if integ is not None:
                    self.counters["newton_iterations"] += integ.counters["newton_iterations"]
            self.counters["substepped_predictions"] += 1
            return StepResult(integ.t, integ.state, integ.z, integ.zd, integ.zd, integ.zdd, 0, 0, 0,
                              self._blocks, False), substeps
        raise NewtonError(f"observer step to t = {t:.6f} s failed without the measurement too, "
                          f"also in 8 substeps: {first_error}") from first_error

    def _commit(self, t: float, step: StepResult, p_new: np.ndarray, jumped: bool = False,
                p_definite: bool = False) -> None:
        """The new estimate replaces the old one: the only place the observer's state changes.

        ``jumped``: a discrete update moved the state, so the last accelerations are not
        those of this trajectory (the next prediction takes no jerk term), and a refresh part
        due now waits for the next update (``refresh_spread``). ``p_definite``: the kernel
        that made ``p_new`` found it positive definite (the test made here otherwise)."""
        if not (p_definite or (isinstance(self.kinematics, CompiledMatrixR)
                               and is_positive_definite(np.ascontiguousarray(p_new)))):
            check_positive_semidefinite("P", p_new, f"at t = {t:.6f} s")   # the compiled test decides the usual case
        self._last_step = None if jumped else (self.z, self.w, self.dw)
        self.t, self.z, self.w, self.dw, self.zd, self.state = t, step.z, step.w, step.dw, step.zd, step.state
        self.p = p_new
        if step.newton_rate is not None:
            self._newton_rate = step.newton_rate
        if step.refreshed:
            self._blocks = step.tangent
        self.counters["steps"] += 1
        self.counters["newton_iterations"] += step.iterations
        if self._refresh is None and self.counters["steps"] % self.refresh_every == 0:
            self._refresh = RefreshInParts(self.layout.n_z, 1 if self.jacobian == "eq10" else self.refresh_spread)
        if self._refresh is not None:
            # an update that corrected the state with a sample is the costly one: its part
            # goes to the next update (never two in a row, so that samples at every step
            # still let a refresh end)
            if jumped and not self._part_deferred:
                self._part_deferred = True
            else:
                self._part_deferred = False
                self._deferred_part = step.state     # made after the estimate is out (run_deferred)


@dataclass
class TwoSizeObserver(EKFObserver):
    """The 2 n_i formulation: trapezoidal rule on both sets of Eq. (13), unknowns (z, w).

    :func:`observer.trapezoidal.two_size_step` on the same Kalman terms; everything else
    (gain, gate, limits, retries) is the n_i observer's.
    """

    _one_call_update: ClassVar[bool] = False     # the one-call update makes the n_i step

    def _step_impl(self, t: float, correction: Correction, prior: _Prior) -> StepResult:
        result = two_size_step(self.kinematics, prior.start, t, self.dt, correction, self.acceleration_tol,
                               self.max_iter, self.fd_step, step_label=f" (observer step {self.counters['steps'] + 1})",
                               first_theta=first_contraction(self._newton_rate, self._contraction_floor))
        self.counters["residual_evaluations"] += result.residual_evaluations
        return StepResult(result.t, result.state, result.z, result.zd, result.w, result.dw, result.iterations,
                          result.residual_evaluations, result.factorizations, self._blocks, False, result.newton_rate)


def _sample_vector(sample: dict[str, np.ndarray]) -> np.ndarray:
    """A checked sample's values (:func:`~observer.sensors.measurement.check_sample`: float
    arrays) as one contiguous vector, in its sensors' order; a single sensor's not copied."""
    if len(sample) == 1:
        return np.ascontiguousarray(next(iter(sample.values())))
    return np.concatenate(list(sample.values()))


def _rejections(innov: Innovation, used: np.ndarray, bound: float) -> tuple[Rejection, ...]:
    """:func:`~observer.filters.filter_interface.gate_rejections`, with none at once where
    every channel of the sample was used (the usual update: no array work)."""
    return () if used.size == len(innov.names) else gate_rejections(innov, bound)


def _product_tables(kinematics: MatrixR, sensors: Mapping[str, Sensor]) -> dict[tuple[str, ...], ProductTable] | None:
    """An empty cache of product tables on the compiled path (:mod:`observer.sensors.product_terms`),
    or None: the reference path, or a sensor without ``product_terms`` (with a
    :class:`CompiledPathWarning` naming it; its sensors are then read in Python)."""
    if not isinstance(kinematics, CompiledMatrixR):
        return None
    plain = [name for name, sensor in sensors.items() if not has_product_terms(sensor)]
    if plain:
        warnings.warn(f"sensor {plain[0]!r} ({type(sensors[plain[0]]).__name__}) has no product_terms: the "
                      "observer reads its sensors through their Python output and partials", CompiledPathWarning,
                      stacklevel=3)
        return None
    return {}


def _coordinate_sensors(sensors: Mapping[str, Sensor]) -> dict[str, tuple[np.ndarray, np.ndarray, tuple[str, ...]]] | None:
    """For sensors that all read coordinates (``h = q[index]``), each one's index, per-sample
    covariance and channel names; None if any reads something else."""
    if not all(isinstance(sensor, CoordinateSensor) for sensor in sensors.values()):
        return None
    return {name: (np.asarray(sensor.index, dtype=np.int64), np.array(sensor.info.sample_covariance, dtype=float),
                   tuple(sensor.info.channels)) for name, sensor in sensors.items()}


def _bias_states(biases, sensors: Mapping[str, Sensor], first: int
                 ) -> tuple[dict[str, int], np.ndarray, np.ndarray]:
    """State index of each channel with an estimated offset, and the P0 and Theta blocks."""
    index: dict[str, int] = {}
    p0, theta = [], []
    for name, (initial, walk) in (biases or {}).items():
        if name not in sensors:
            raise ValueError(f"biases: unknown sensor {name!r}; the observer has {list(sensors)}")
        channels = sensors[name].info.channels
        initial, walk = np.broadcast_to(initial, len(channels)), np.broadcast_to(walk, len(channels))
        for channel, s0, sw in zip(channels, initial, walk):
            if not (np.isfinite(s0) and s0 > 0.0 and np.isfinite(sw) and sw >= 0.0):
                raise ValueError(f"biases[{name!r}] for {channel!r}: initial std {s0!r} must be positive, "
                                 f"random-walk std {sw!r} non-negative")
            index[channel] = first + len(index)
            p0.append(s0**2)
            theta.append(sw**2)
    return index, np.diag(p0).reshape(len(p0), len(p0)), np.diag(theta).reshape(len(theta), len(theta))


def _observer_sensors(kinematics: MatrixR, xi: np.ndarray | None, names: Sequence[str] | None,
                      sensors: Sequence[Sensor] | Mapping[str, Sensor] | None, dt: float) -> dict[str, Sensor]:
    """The observer's sensors: given, or the paper's ``h = z`` with intensity ``xi``."""
    if (xi is None) == (sensors is None):
        raise ValueError("give either xi (the paper's sensors h = z) or sensors, not both or neither")
    if sensors is not None:
        table = dict(sensors) if isinstance(sensors, Mapping) else sensor_table(list(sensors))
        if not table:
            raise ValueError("sensors: at least one sensor is needed")
        return table
    ni = kinematics.n_independent
    xi = check_covariance("Xi", xi, ni)
    return {"z": coordinate_sensor(kinematics, "z", names, xi / dt)}
