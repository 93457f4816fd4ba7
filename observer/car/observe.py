"""The multibody observer on the car with a sensor set, fed with measured data: one run.

From a recorded run of the real car (the prototype's ``VehicleRun``, whose ``sensors`` are
the true channels), :func:`observe_car` makes the measured data of a
:class:`~observer.car.sensors.SensorSet` (:func:`vehicle.sensor_noise.measured_samples`:
multirate samples with bias, noise and quantization, or the true channels at each
sensor's period with ``noise=False``), the inputs (the maneuver's exact functions, or the
steering sensor's rack travel and the engine-map torque estimate through
:class:`~observer.car.inputs.InputConditioner`), runs the observer and returns an
:class:`~observer.observer_run.ObserverRun` with the motion it estimated (a VehicleRun)
and the virtual sensors (:mod:`observer.car.virtual_sensors`), their standard deviations
every ``std_every`` steps.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from observer.car.inputs import InputConditioner, InputSample
from observer.car.sensors import SENSOR_SETS, SensorSet
from observer.car.simulate import _Recorder, car_observer
from observer.car.virtual_sensors import CarVirtualSensors
from observer.observer_run import ObserverRun, run_observer, samples_from_arrays
from observer.filters.filter_interface import one_blas_thread
from vehicle.maneuver import Maneuver
from vehicle.measurements import SENSOR_CHANNELS, vehicle_quantities
from vehicle.parameters import VehicleParameters
from vehicle.run import VehicleRun
from vehicle.sensor_noise import measured_inputs, measured_samples


def _exact_samples(truth: VehicleRun, groups: tuple[str, ...], specs) -> tuple[dict, dict]:
    """The true channels at each sensor's own period (rows 0, m, 2m, ...), NaN between."""
    n = len(truth.time)
    values, masks = {}, {}
    for g in groups:
        period = specs[g].sample_period_s if g in specs else truth.dt
        m = max(1, int(round(period / truth.dt)))
        mask = np.zeros(n, dtype=bool)
        mask[::m] = True
        v = np.full((n, len(SENSOR_CHANNELS[g])), np.nan)
        v[mask] = truth.sensors[g][mask]
        values[g], masks[g] = v, mask
    return values, masks


@dataclass(frozen=True)
class CarMeasurements:
    """What the car's sensors reported on a run: per group ``(N, k)`` values (NaN where the
    sensor did not sample or has no signal) and ``(N,)`` sampled masks, and the two
    measured inputs held at every step (rack travel from the steering sensor, the
    engine-map torque on each rear wheel), on the run's time grid."""

    time: np.ndarray
    values: dict[str, np.ndarray]
    sampled: dict[str, np.ndarray]
    rack_m: np.ndarray
    rear_torque_N_m: np.ndarray
    noise: bool

    def samples(self, groups: tuple[str, ...]):
        """``samples(k)``: the groups that sampled at row k (:func:`run_observer`)."""
        missing = [g for g in groups if g not in self.values]
        if missing:
            raise ValueError(f"no measurements of {missing}; made for {tuple(self.values)}")
        return samples_from_arrays(self.values, self.sampled, groups=groups)


def car_measurements(params: VehicleParameters, truth: VehicleRun, groups: tuple[str, ...],
                     rng: np.random.Generator | None, *, noise: bool = True, gnss: str = "rtk") -> CarMeasurements:
    """Measured data of ``groups`` (and the steering, for the inputs) from ``truth``'s true channels.

    ``noise=True``: :func:`vehicle.sensor_noise.measured_samples` and
    :func:`~vehicle.sensor_noise.measured_inputs` with the error models of
    ``params.sensors`` (GNSS of grade ``gnss``), every draw from ``rng``; ``noise=False``:
    the true channels at each sensor's own period and the true inputs.
    """
    groups = tuple(dict.fromkeys((*groups, "steering")))
    missing = [g for g in groups if g not in truth.sensors]
    if missing:
        raise ValueError(f"the truth run has no true channels of {missing}: record it with the sensors")
    specs = params.sensors.noise(gnss)
    t = truth.time
    if noise:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"noise=True needs a seeded numpy.random.Generator, got {rng!r}")
        measured = measured_samples(t, truth.sensors, specs, rng, groups=groups)
        values, masks = dict(measured.values), dict(measured.sampled)
        rack, torque = measured_inputs(t, truth.rack, truth.torque_input, params.sensors, rng,
                                       rack_samples=values["steering"][:, 0])
    else:
        values, masks = _exact_samples(truth, groups, specs)
        rack, torque = np.asarray(truth.rack, dtype=float), np.asarray(truth.torque_input, dtype=float)
    return CarMeasurements(t, values, masks, np.asarray(rack, float), np.asarray(torque, float), noise)


def observe_car(
    params: VehicleParameters,
    maneuver: Maneuver,
    truth: VehicleRun,
    sensor_set: SensorSet | str,
    measurements: CarMeasurements,
    *,
    covariances=None,
    gnss: str = "rtk",
    std_every: int = 20,
    formulation: str = "n_i",
    **options,
) -> ObserverRun:
    """The car's EKF observer with the sensors of ``sensor_set`` on ``measurements`` of ``truth``.

    Parameters
    ----------
    params
        The model's parameters (the +100 kg "model" variant for the paper's gap).
    maneuver
        The maneuver (exact inputs where the set says so).
    truth
        The prototype's run (its time grid; the motion is not read).
    sensor_set
        A :class:`~observer.car.sensors.SensorSet` or its name in
        :data:`~observer.car.sensors.SENSOR_SETS`.
    measurements
        :func:`car_measurements` of the set's groups on ``truth`` (the same for every
        estimator compared on it).
    covariances, gnss, formulation, options
        As :func:`observer.car.simulate.car_observer` (``gnss``: the noise the GNSS
        sensors assume).
    std_every
        Steps between the virtual sensors' standard deviations (each costs 28 kinematic
        evaluations).
    """
    sset = SENSOR_SETS[sensor_set] if isinstance(sensor_set, str) else sensor_set
    if std_every < 1:
        raise ValueError(f"std_every = {std_every!r} must be at least 1")
    t = measurements.time
    if len(t) != len(truth.time) or not np.allclose(t, truth.time, rtol=0.0, atol=1e-12):
        raise ValueError("measurements and truth are on different time grids")
    samples = measurements.samples(sset.measured)
    if sset.inputs == "exact":
        inputs, u0, source = None, None, maneuver
    else:
        rack, torque = measurements.rack_m, measurements.rear_torque_N_m
        conditioner = InputConditioner(float(t[0]), float(rack[0]), float(torque[0]))
        u0, source = conditioner.sample(), None

        def inputs(k: int) -> InputSample:
            return conditioner.update(float(t[k]), float(rack[k]), float(torque[k]))

    car, obs = car_observer(params, source, truth.dt, float(t[0]), covariances, formulation=formulation,
                            sensors=sset.measured, gnss=gnss, u0=u0, **options)
    rec = _Recorder(car, len(t) - 1)
    rec.record(obs.state, obs.z, obs.dw)
    virtual = CarVirtualSensors(car)
    std_values: list[dict] = []

    kinematic = slice(0, obs.layout.parameters.start)     # the (z, w) block of P

    def record(k: int, est) -> None:
        rec.record(obs.state, obs.z, obs.dw)
        if k % std_every == 0:
            std_values.append(virtual.evaluate(obs.state, obs.p[kinematic, kinematic]).std)

    with one_blas_thread():
        std_values.append(virtual.evaluate(obs.state, obs.p[kinematic, kinematic]).std)
        result = run_observer(obs, t, samples, inputs, on_update=record)
    motion = rec.run(maneuver, truth.dt, result.cpu_time_s, result.wall_time_s, obs.counters["newton_iterations"],
                     obs.counters["tangent_evaluations"])
    std_time = t[::std_every][:len(std_values)]
    std = {name: np.array([v[name] if v[name].size > 1 else v[name][0] for v in std_values])
           for name in std_values[0]}
    return dataclasses.replace(result, virtual=vehicle_quantities(motion), virtual_std_time=std_time,
                               virtual_std=std, motion=motion)
