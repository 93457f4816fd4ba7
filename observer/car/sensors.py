"""The car's sensors as measurement models, defined as :data:`vehicle.measurements.SENSOR_CHANNELS`.

=============  ======================================================================
group          measurement model (:mod:`observer.sensors.kinds`)
=============  ======================================================================
accelerometer  :class:`BodyAccelerometer` on the chassis at ``params.sensors.imu_m``
gyro           :class:`BodyGyro` on the chassis
wheel_speed    :class:`CoordinateRateSensor` on the four wheel angles ``theta``
steering       :class:`ProjectedDisplacementSensor`: the rack's travel along chassis y
suspension     :class:`CoordinateSensor` on the four spring lengths ``d``
gnss_position  :class:`PointPositionSensor` at ``params.sensors.gnss_antenna_m``
gnss_velocity  :class:`PointVelocitySensor` there
paper          :class:`CoordinateSensor` on the 14 independent coordinates
=============  ======================================================================

Noise the filters assume (:attr:`SensorInfo.noise_std`): per channel
``sqrt(noise^2 + bias^2 + resolution^2 / 12)`` of the parameter file's error model
(``[sensors.<group>]``). A constant offset the filter does not estimate is, to the filter,
an error of that size on every sample; counting it keeps the gain from trusting a channel
beyond its accuracy. The paper's channels take
:class:`~observer.car.covariances.ObserverCovariances`'s ``sensor_std``.

The steering sensor reads an input of the model (the rack is driven, ``Phi_t``): along the
constraint manifold its C1 and C2 vanish, so it carries no information on the state and
the sensor sets use it as the input it is (:class:`SensorSet`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from observer.car.covariances import ObserverCovariances
from observer.car.model import CarModel
from observer.natural.coordinates import block
from observer.sensors.kinds import (
    BodyAccelerometer, BodyGyro, CoordinateRateSensor, CoordinateSensor, PointPositionSensor, PointVelocitySensor,
    ProjectedDisplacementSensor,
)
from observer.sensors.measurement import Sensor, SensorInfo
from vehicle.measurements import CHANNEL_NAMES, CHANNEL_UNITS, SENSOR_CHANNELS, SENSOR_UNITS
from vehicle.parameters import SensorNoise


@dataclass(frozen=True)
class SensorSet:
    """Which sensors correct the observer and which signals are its inputs."""

    name: str
    measured: tuple[str, ...]
    inputs: str      # "exact": the maneuver's functions; "measured": steering sensor and torque estimate


#: The sensor sets of ``studies.sensor_sets``.
SENSOR_SETS: dict[str, SensorSet] = {
    "paper": SensorSet("paper", ("paper",), "exact"),
    "esc": SensorSet("esc", ("accelerometer", "gyro", "wheel_speed"), "measured"),
    "esc_gnss": SensorSet("esc_gnss", ("accelerometer", "gyro", "wheel_speed", "gnss_position", "gnss_velocity"),
                          "measured"),
    "esc_suspension": SensorSet("esc_suspension", ("accelerometer", "gyro", "wheel_speed", "suspension"),
                                "measured"),
}


def filter_std(noise: SensorNoise, bias_estimated: bool = False) -> tuple[float, ...]:
    """``sqrt(noise^2 + bias^2 + resolution^2 / 12)`` per channel (module docstring); without
    the bias term where the observer estimates the offset."""
    var = np.square(noise.noise_std) + noise.resolution**2 / 12.0
    if not bias_estimated:
        var = var + np.square(noise.bias_std)
    return tuple(float(v) for v in np.sqrt(var))


#: a residual sensor offset drifts slowly (temperature): the random walk of an estimated
#: bias reaches one ``bias_std`` in this time (judgement; a run lasts about 20 s)
BIAS_DRIFT_TIME_S = 60.0


def bias_states(car: CarModel, groups: Sequence[str]) -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
    """The ``biases`` option of the EKF for the sensor groups whose offsets it estimates:
    initial std ``bias_std`` of the parameter file, random walk ``bias_std / sqrt(T)``
    with ``T = BIAS_DRIFT_TIME_S``; a group without a bias figure raises."""
    noise = car.params.sensors.noise()
    out = {}
    for g in groups:
        std = tuple(float(x) for x in noise[g].bias_std)
        if not all(x > 0.0 for x in std):
            raise ValueError(f"sensor {g!r} has no bias figure (bias_std = {std}) to estimate an offset from")
        out[g] = (std, tuple(x / np.sqrt(BIAS_DRIFT_TIME_S) for x in std))
    return out


def car_sensors(car: CarModel, gnss: str = "rtk", paper_std: Sequence[float] | None = None,
                estimated_bias: Sequence[str] = ()) -> dict[str, Sensor]:
    """Every sensor group of :data:`vehicle.measurements.SENSOR_CHANNELS` on the in-house car.

    Parameters
    ----------
    car
        The assembled car.
    gnss
        The GNSS grade whose noise the GNSS sensors assume (``"standard"`` or ``"rtk"``).
    paper_std
        Per-sample standard deviations of the 14 paper channels (default:
        :class:`~observer.car.covariances.ObserverCovariances`).
    estimated_bias
        Groups whose offsets the observer estimates (:func:`bias_states`): their noise
        leaves the bias out.
    """
    params, system = car.params, car.system
    n = system.n
    spec = params.sensors
    noise = spec.noise(gnss)
    p1 = np.asarray(params.p1_m)
    chassis = car.chassis

    def info(group: str, std: Sequence[float], period: float | None) -> SensorInfo:
        channels = SENSOR_CHANNELS[group]
        return SensorInfo(group, channels, (SENSOR_UNITS[group],) * len(channels), tuple(std), period)

    def measured(group: str) -> SensorInfo:
        return info(group, filter_std(noise[group], group in estimated_bias), noise[group].sample_period_s)

    antenna = chassis.point(np.asarray(spec.gnss_antenna_m) - p1)
    rack_rest = chassis.point(np.asarray(params.rack.centre_m) - p1)

    paper = tuple(ObserverCovariances().sensor_std if paper_std is None else paper_std)
    sensors: list[Sensor] = [
        BodyAccelerometer(measured("accelerometer"), chassis, tuple(np.asarray(spec.imu_m) - p1),
                          tuple(system.gravity), n),
        BodyGyro(measured("gyro"), chassis, n),
        CoordinateRateSensor(measured("wheel_speed"), tuple(c.angle for c in car.corners), n),
        ProjectedDisplacementSensor(measured("steering"), block(car.rack.origin), rack_rest,
                                    block(chassis.axes[1]), n),
        CoordinateSensor(measured("suspension"), tuple(c.distance for c in car.corners), n),
        PointPositionSensor(measured("gnss_position"), antenna, n),
        PointVelocitySensor(measured("gnss_velocity"), antenna, n),
        CoordinateSensor(SensorInfo("paper", CHANNEL_NAMES, tuple(CHANNEL_UNITS[c] for c in CHANNEL_NAMES), paper),
                         tuple(int(i) for i in car.kinematics.iz), n),
    ]
    return {s.info.name: s for s in sensors}
