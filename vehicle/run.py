"""A recorded run of the car, whatever engine produced it: data, checks, export.

Produced by the Exudyn prototype (vehicle/prototype.py) and by the in-house model, so that
studies compare them sample by sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vehicle.measurements import CHANNEL_NAMES


class SimulationError(RuntimeError):
    """A simulation diverged or its Newton iteration failed; the message says when."""


@dataclass(frozen=True)
class VehicleRun:
    """A recorded run of the car (any engine): the 14 measured channels and the reference motion.

    Arrays have one row per sample (t = 0 and every step). Angles in rad.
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

    def until(self, t_end: float) -> VehicleRun:
        """The run's first samples, up to and including ``t_end`` (cost figures kept)."""
        n = int(np.searchsorted(self.time, t_end + 1e-9 * max(1.0, abs(t_end)), side="right"))
        if n < 2:
            raise ValueError(f"t_end = {t_end!r} s keeps fewer than two samples of the run")
        values = {}
        for f in self.__dataclass_fields__.values():
            v = getattr(self, f.name)
            values[f.name] = v[:n] if isinstance(v, np.ndarray) and v.shape[:1] == self.time.shape else v
        values["steps"] = n - 1
        return VehicleRun(**values)

    def check_finite(self) -> None:
        """Raise :class:`SimulationError` at the first non-finite sample."""
        for name in ("channels", "com", "cardan", "com_velocity", "tire_force"):
            arr = getattr(self, name).reshape(len(self.time), -1)
            bad = ~np.all(np.isfinite(arr), axis=1)
            if bad.any():
                i = int(np.argmax(bad))
                raise SimulationError(f"non-finite '{name}' at t = {self.time[i]:.4f} s (step {i})")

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
        """All arrays and scalars into one compressed ``.npz``."""
        data = {f.name: getattr(self, f.name) for f in self.__dataclass_fields__.values()}
        data["channel_names"] = np.asarray(self.channel_names)
        np.savez_compressed(path, **data)

    @classmethod
    def load_npz(cls, path) -> VehicleRun:
        """Read a run written by :meth:`save_npz`."""
        with np.load(path) as z:
            kwargs = {}
            for f in cls.__dataclass_fields__.values():
                v = z[f.name]
                if f.name == "channel_names":
                    kwargs[f.name] = tuple(str(x) for x in v)
                elif v.ndim == 0:
                    kwargs[f.name] = v.item()
                else:
                    kwargs[f.name] = v
        return cls(**kwargs)
