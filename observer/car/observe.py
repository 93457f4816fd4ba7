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


def observe_car(
    params: VehicleParameters,
    maneuver: Maneuver,
    truth: VehicleRun,
    sensor_set: SensorSet | str,
    rng: np.random.Generator | None = None,
    *,
    noise: bool = True,
    covariances=None,
    gnss: str = "rtk",
    std_every: int = 20,
    formulation: str = "n_i",
    t_end: float | None = None,
    **options,
) -> ObserverRun:
    """The car's EKF observer with the sensors of ``sensor_set`` on measured data of ``truth``.

    Parameters
    ----------
    params
        The model's parameters (the +100 kg "model" variant for the paper's gap); the
        sensors' error models are taken from ``params.sensors`` (the same file).
    maneuver
        The maneuver (exact inputs where the set says so).
    truth
        The prototype's run with its true sensor channels.
    sensor_set
        A :class:`~observer.car.sensors.SensorSet` or its name in
        :data:`~observer.car.sensors.SENSOR_SETS`.
    rng
        The seeded generator of the measurement errors (needed with ``noise=True``).
    noise
        Sensor errors on (``measured_samples``) or the true channels at each sensor's period.
    covariances, gnss, formulation, options
        As :func:`observer.car.simulate.car_observer`.
    std_every
        Steps between the virtual sensors' standard deviations (each costs 28 kinematic
        evaluations).
    t_end
        Stop there (default: the end of ``truth``).
    """
    sset = SENSOR_SETS[sensor_set] if isinstance(sensor_set, str) else sensor_set
    if t_end is not None:
        truth = truth.until(t_end)
    missing = [g for g in (*sset.measured, "steering") if g not in truth.sensors]
    if missing:
        raise ValueError(f"the truth run has no true channels of {missing}: record it with the sensors")
    if noise and not isinstance(rng, np.random.Generator):
        raise TypeError(f"noise=True needs a seeded numpy.random.Generator, got {rng!r}")
    if std_every < 1:
        raise ValueError(f"std_every = {std_every!r} must be at least 1")
    specs = params.sensors.noise(gnss)
    if noise:
        measured = measured_samples(truth.time, truth.sensors, specs, rng, groups=(*sset.measured, "steering"))
        values, masks = dict(measured.values), dict(measured.sampled)
    else:
        values, masks = _exact_samples(truth, (*sset.measured, "steering"), specs)
    samples = samples_from_arrays(values, masks, groups=sset.measured)
    t = truth.time
    if sset.inputs == "exact":
        inputs, u0, source = None, None, maneuver
    else:
        if noise:
            rack, torque = measured_inputs(t, truth.rack, truth.torque_input, params.sensors, rng,
                                           rack_samples=values["steering"][:, 0])
        else:
            rack = np.asarray(truth.rack, dtype=float)
            torque = np.asarray(truth.torque_input, dtype=float)
        conditioner = InputConditioner(float(t[0]), float(rack[0]), float(torque[0]))
        u0 = conditioner.sample()
        source = None

        def inputs(k: int) -> InputSample:
            return conditioner.update(float(t[k]), float(rack[k]), float(torque[k]))

    car, obs = car_observer(params, source, truth.dt, float(t[0]), covariances, formulation=formulation,
                            sensors=sset.measured, gnss=gnss, u0=u0, **options)
    rec = _Recorder(car, len(t) - 1)
    rec.record(obs.state, obs.z, obs.dw)
    virtual = CarVirtualSensors(car)
    std_rows = list(range(0, len(t), std_every))
    std_values: list[dict] = []

    def record(k: int, est) -> None:
        rec.record(obs.state, obs.z, obs.dw)
        if k % std_every == 0:
            std_values.append(virtual.evaluate(obs.state, obs.p).std)

    with one_blas_thread():
        std_values.append(virtual.evaluate(obs.state, obs.p).std)
        result = run_observer(obs, t, samples, inputs, on_update=record)
    motion = rec.run(maneuver, truth.dt, result.cpu_time_s, result.wall_time_s, obs.counters["newton_iterations"],
                     obs.counters["tangent_evaluations"])
    std_time = t[std_rows[:len(std_values)]]
    std = {name: np.array([v[name] if v[name].size > 1 else v[name][0] for v in std_values])
           for name in std_values[0]}
    return dataclasses.replace(result, virtual=vehicle_quantities(motion), virtual_std_time=std_time,
                               virtual_std=std, motion=motion)
