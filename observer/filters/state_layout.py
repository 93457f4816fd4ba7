"""Where each part of a filter's state vector sits: ``x = (z, w, p)``.

``z`` the independent positions, ``w`` their velocities (both n_i) and ``p`` estimated
parameters (none yet; a bias or a mass would go there). The filters index x through this
object instead of writing ``2 n_i`` and ``x[:n_i]``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StateLayout:
    """Slices of z, w and the parameters in the state vector."""

    n_z: int
    n_parameters: int = 0

    def __post_init__(self) -> None:
        if self.n_z < 1 or self.n_parameters < 0:
            raise ValueError(f"state layout needs n_z >= 1 and n_parameters >= 0, got {self.n_z}, {self.n_parameters}")

    @property
    def size(self) -> int:
        return 2 * self.n_z + self.n_parameters

    @property
    def z(self) -> slice:
        return slice(0, self.n_z)

    @property
    def w(self) -> slice:
        return slice(self.n_z, 2 * self.n_z)

    @property
    def parameters(self) -> slice:
        return slice(2 * self.n_z, self.size)
