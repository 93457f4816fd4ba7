"""Covariances of the car observer: Theta (process), Xi (measurement), P0 (initial).

Defaults, per channel of :data:`vehicle.measurements.CHANNEL_NAMES`, as standard
deviations (the matrices are diagonal, variances):

* Xi, the sensors (continuous-time measurement-noise intensity, variance x seconds per
  sample at 1 ms): p1 position 1 mm, unit-vector components 1e-4, suspension distances
  0.1 mm, wheel angles 1 mrad;
* Theta, the model error: positions 1e-5 per sqrt(s) (the model's kinematics are exact),
  velocities 0.3 (m/s or rad/s) per sqrt(s), which admits an acceleration error of the
  order of what 100 kg of unmodelled mass causes;
* P0, the initial estimate: positions 1 cm / 0.01, velocities 0.1.

Larger Xi trusts the model more: the estimate is smoother but keeps more of the model's
bias (the paper's trade-off in Section 7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_I = 14


def _diag(values: list[float]) -> np.ndarray:
    return np.diag(np.square(np.asarray(values, dtype=float)))


@dataclass(frozen=True)
class ObserverCovariances:
    """Standard deviations per channel; ``xi_scale`` multiplies Xi (the sweep's knob)."""

    sensor_std: tuple[float, ...] = (1e-3,) * 3 + (1e-4,) * 3 + (1e-4,) * 4 + (1e-3,) * 4
    position_process_std: float = 1e-5
    velocity_process_std: float = 0.3
    initial_position_std: float = 1e-2
    initial_velocity_std: float = 0.1
    xi_scale: float = 1.0
    dt: float = 1e-3

    def __post_init__(self) -> None:
        if len(self.sensor_std) != N_I:
            raise ValueError(f"sensor_std needs {N_I} values, got {len(self.sensor_std)}")
        values = (*self.sensor_std, self.position_process_std, self.velocity_process_std,
                  self.initial_position_std, self.initial_velocity_std, self.xi_scale, self.dt)
        if not all(np.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"covariance parameters must be positive and finite, got {values}")

    @property
    def xi(self) -> np.ndarray:
        """Measurement-noise intensity: sample variance times the sampling period."""
        return self.xi_scale * _diag(list(self.sensor_std)) * self.dt

    @property
    def theta(self) -> np.ndarray:
        return _diag([self.position_process_std] * N_I + [self.velocity_process_std] * N_I)

    @property
    def p0(self) -> np.ndarray:
        return _diag([self.initial_position_std] * N_I + [self.initial_velocity_std] * N_I)
