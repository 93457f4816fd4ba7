"""A recorded run of the car, whatever engine produced it: data, checks, export.

Produced by the Exudyn prototype (vehicle/prototype.py) and by the in-house model, so that
studies compare them sample by sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vehicle.measurements import CHANNEL_NAMES, SENSOR_CHANNELS

#: prefix of the ``.npz`` keys that hold the sensor groups (``sensor__accelerometer``, ...)
SENSOR_KEY_PREFIX = "sensor__"


class SimulationError(RuntimeError):
    """A simulation diverged or its Newton iteration failed; the message says when."""


@dataclass(frozen=True)
class VehicleRun:
    """A recorded run of the car (any engine): the 14 measured channels and the reference motion.

    Arrays have one row per sample (t = 0 and every step). Angles in rad.

    ``sensors`` holds the true values of the car's sensors (issue 9): group name of
    :data:`vehicle.measurements.SENSOR_CHANNELS` -> ``(N, k)`` array, one row per sample and
    one column per channel in the order of ``SENSOR_CHANNELS[group]``. Empty when the
    engine records none (and for runs saved before the sensors existed). Any subset of the
    groups may be present; a present group has all its channels.
    """

    time: np.ndarray
    channels: np.ndarray                 # (N, 14), see vehicle.measurements.CHANNEL_NAMES
    com: np.ndarray                      # (N, 3) chassis centre of mass, ground frame
    cardan: np.ndarray                   # (N, 3) roll, pitch, yaw (Z-Y-X Cardan)
    chassis_rotation: np.ndarray         # (N, 3, 3)
    com_velocity: np.ndarray             # (N, 3)
    com_acceleration: np.ndarray         # (N, 3)
    chassis_angular_velocity: np.ndarray  # (N, 3)
    tire_force: np.ndarray               # (N, 4, 3) force on each wheel (fl, fr, rl, rr), ground frame
    wheel_angular_velocity: np.ndarray   # (N, 4, 3)
    rack: np.ndarray                     # (N,) rack displacement achieved by the driver
    rack_input: np.ndarray               # (N,) rack displacement demanded by the maneuver
    torque_input: np.ndarray             # (N,) torque on each rear wheel
    dt: float
    steps: int
    cpu_time_s: float
    wall_time_s: float
    newton_iterations: int
    jacobian_evaluations: int
    channel_names: tuple[str, ...] = CHANNEL_NAMES
    sensors: dict[str, np.ndarray] = field(default_factory=dict)
    wheel_spin_axis: np.ndarray | None = None   # (N, 4, 3) unit spin axis of each wheel, ground frame

    def __post_init__(self) -> None:
        """Check the sensor groups: known names, ``(N, k)`` with ``k = len(SENSOR_CHANNELS[group])``.

        Raises
        ------
        ValueError
            Naming the group and its shape.
        """
        object.__setattr__(self, "sensors", {g: np.asarray(v, dtype=float) for g, v in self.sensors.items()})
        n = len(self.time)
        for group, values in self.sensors.items():
            if group not in SENSOR_CHANNELS:
                raise ValueError(f"sensor group {group!r} is not one of vehicle.measurements.SENSOR_CHANNELS "
                                 f"({', '.join(SENSOR_CHANNELS)})")
            shape = np.shape(values)
            k = len(SENSOR_CHANNELS[group])
            if shape != (n, k):
                raise ValueError(f"sensor group {group!r} has shape {shape}, expected ({n}, {k}): one row per "
                                 f"sample, columns {SENSOR_CHANNELS[group]}")

    def until(self, t_end: float) -> VehicleRun:
        """The run's first samples, up to and including ``t_end`` (cost figures kept)."""
        n = int(np.searchsorted(self.time, t_end + 1e-9 * max(1.0, abs(t_end)), side="right"))
        if n < 2:
            raise ValueError(f"t_end = {t_end!r} s keeps fewer than two samples of the run")
        values = {}
        for f in self.__dataclass_fields__.values():
            v = getattr(self, f.name)
            values[f.name] = v[:n] if isinstance(v, np.ndarray) and v.shape[:1] == self.time.shape else v
        values["sensors"] = {group: v[:n] for group, v in self.sensors.items()}
        values["steps"] = n - 1
        return VehicleRun(**values)

    def check_finite(self) -> None:
        """Raise :class:`SimulationError` at the first non-finite sample.

        The reference arrays first, then each sensor group; a sensor's message names the
        group and the channel (the first non-finite one of that sample).
        """
        for name in ("channels", "com", "cardan", "com_velocity", "tire_force"):
            arr = getattr(self, name).reshape(len(self.time), -1)
            bad = ~np.all(np.isfinite(arr), axis=1)
            if bad.any():
                i = int(np.argmax(bad))
                raise SimulationError(f"non-finite '{name}' at t = {self.time[i]:.4f} s (step {i})")
        for group, values in self.sensors.items():
            finite = np.isfinite(values)
            bad = ~np.all(finite, axis=1)
            if bad.any():
                i = int(np.argmax(bad))
                k = int(np.argmin(finite[i]))
                raise SimulationError(f"non-finite sensor '{group}' channel '{SENSOR_CHANNELS[group][k]}' "
                                      f"= {float(values[i, k])!r} at t = {self.time[i]:.4f} s (step {i})")

    @property
    def speed(self) -> np.ndarray:
        """Horizontal speed of the chassis centre of mass, m/s."""
        return np.hypot(self.com_velocity[:, 0], self.com_velocity[:, 1])

    @property
    def lateral_acceleration(self) -> np.ndarray:
        """CoM acceleration along the chassis y axis projected on the road, m/s^2."""
        lateral = self.chassis_rotation[:, :, 1].copy()
        lateral[:, 2] = 0.0
        lateral /= np.linalg.norm(lateral, axis=1, keepdims=True)
        return np.einsum("ij,ij->i", self.com_acceleration, lateral)

    def save_npz(self, path) -> None:
        """All arrays and scalars into one compressed ``.npz``; sensor group ``g`` as key ``sensor__g``."""
        data = {f.name: getattr(self, f.name) for f in self.__dataclass_fields__.values()
                if f.name != "sensors" and getattr(self, f.name) is not None}
        data["channel_names"] = np.asarray(self.channel_names)
        for group, values in self.sensors.items():
            data[SENSOR_KEY_PREFIX + group] = np.asarray(values)
        np.savez_compressed(path, **data)

    @classmethod
    def load_npz(cls, path) -> VehicleRun:
        """Read a run written by :meth:`save_npz` (a file without sensor keys: ``sensors`` empty)."""
        with np.load(path) as z:
            kwargs = {"sensors": {key[len(SENSOR_KEY_PREFIX):]: z[key] for key in z.files
                                  if key.startswith(SENSOR_KEY_PREFIX)}}
            for f in cls.__dataclass_fields__.values():
                if f.name == "sensors" or (f.name not in z.files and f.default is None):
                    continue
                v = z[f.name]
                if f.name == "channel_names":
                    kwargs[f.name] = tuple(str(x) for x in v)
                elif v.ndim == 0:
                    kwargs[f.name] = v.item()
                else:
                    kwargs[f.name] = v
        return cls(**kwargs)
