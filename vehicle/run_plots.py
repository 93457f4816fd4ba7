"""Figures of a :class:`vehicle.run.VehicleRun` (headless: the Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vehicle.iso_course import Lane  # noqa: E402
from vehicle.maneuver import Maneuver  # noqa: E402
from vehicle.measurements import CHANNEL_UNITS  # noqa: E402
from vehicle.run import VehicleRun  # noqa: E402


def _finish_time_panels(fig, axes, path: Path, dpi: int = 120) -> None:
    """Grid, time label on the last panel, save and close."""
    axes[-1].set_xlabel("time (s)")
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def plot_inputs(maneuver: Maneuver, path: Path, n: int = 4581) -> None:
    """The paper's Fig. 3: rack displacement and rear-wheel torque against time."""
    t = np.linspace(0.0, maneuver.t_end_s, n)
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    a0.plot(t, 1e3 * maneuver.rack_m.value(t), color="tab:blue")
    a0.set_ylabel("rack displacement (mm)\n+ = left = steers right")
    a0.set_title(f"Inputs: {maneuver.name}")
    a1.plot(t, maneuver.rear_torque_N_m.value(t), color="tab:red")
    a1.set_ylabel("torque per rear wheel (N m)")
    _finish_time_panels(fig, (a0, a1), path)


def plot_path(run: VehicleRun, corners_xy: np.ndarray, lanes: tuple[Lane, ...], violation: np.ndarray,
              path: Path) -> None:
    """Path of the body through the ISO 3888-1 cones (lateral scale exaggerated)."""
    fig, ax = plt.subplots(figsize=(11, 4))
    x0 = lanes[0].x_start - 20.0
    x1 = lanes[-1].x_end + 20.0
    sel = (run.com[:, 0] >= x0) & (run.com[:, 0] <= x1)
    for k, style in zip(range(4), ("-", "-", "--", "--")):
        ax.plot(corners_xy[sel, k, 0], corners_xy[sel, k, 1], style, lw=0.8, color="0.5",
                label="body corners" if k == 0 else None)
    ax.plot(run.com[sel, 0], run.com[sel, 1], color="tab:blue", lw=1.5, label="centre of mass")
    for lane in lanes:
        for side in (-1, 1):
            y = lane.y_centre + side * 0.5 * lane.width
            xs = np.linspace(lane.x_start, lane.x_end, max(2, int((lane.x_end - lane.x_start) / 5) + 1))
            ax.plot(xs, np.full_like(xs, y), "^", color="tab:orange", ms=5,
                    label="cones" if (lane is lanes[0] and side == -1) else None)
            ax.plot([lane.x_start, lane.x_end], [y, y], color="tab:orange", lw=0.6)
    ax.set_xlim(x0, x1)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"ISO 3888-1 double lane change: max cone violation {violation.max() * 1e3:.1f} mm")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_speed_lateral(run: VehicleRun, path: Path) -> None:
    """Speed and lateral acceleration against time."""
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    a0.plot(run.time, 3.6 * run.speed)
    a0.axhspan(88.0, 92.0, color="tab:green", alpha=0.15, label="88-92 km/h")
    a0.set_ylabel("speed (km/h)")
    a0.legend(loc="lower right")
    a1.plot(run.time, run.lateral_acceleration, color="tab:purple")
    a1.set_ylabel("lateral acceleration (m/s$^2$)")
    _finish_time_panels(fig, (a0, a1), path)


def plot_channels(run: VehicleRun, path: Path, label: str = "prototype") -> None:
    """The 14 measured channels of one run, one panel each."""
    plot_channel_overlay({label: run}, path)


_STYLES = ("-", "--", ":", "-.")


def plot_channel_overlay(runs: dict[str, VehicleRun], path: Path) -> None:
    """The 14 measured channels of several runs, overlaid, one panel each."""
    fig, axes = plt.subplots(5, 3, figsize=(11, 11), sharex=True)
    first = next(iter(runs.values()))
    for k, (ax, name) in enumerate(zip(axes.flat, first.channel_names)):
        for (label, run), style in zip(runs.items(), _STYLES):
            ax.plot(run.time, run.channels[:, k], style, lw=1.0, label=label)
        ax.set_title(f"{name} ({CHANNEL_UNITS[name]})", fontsize=9)
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    axes.flat[-1].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


BODY_QUANTITIES = (
    ("com_x", "CoM x (m)"), ("com_y", "CoM y (m)"), ("com_z", "CoM z (m)"),
    ("roll", "roll (deg)"), ("pitch", "pitch (deg)"), ("yaw", "yaw (deg)"),
)


def body_quantities(run: VehicleRun) -> dict[str, np.ndarray]:
    """The six quantities of the paper's Fig. 4: CoM coordinates (m), Cardan angles (deg)."""
    deg = np.degrees(run.cardan)
    return {"com_x": run.com[:, 0], "com_y": run.com[:, 1], "com_z": run.com[:, 2],
            "roll": deg[:, 0], "pitch": deg[:, 1], "yaw": deg[:, 2]}


def plot_body_overlay(runs: dict[str, VehicleRun], path: Path, title: str = "") -> None:
    """Chassis CoM coordinates and Cardan angles of several runs (the paper's Fig. 4)."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    values = {label: body_quantities(run) for label, run in runs.items()}
    for ax, (key, label) in zip(axes.T.flat, BODY_QUANTITIES):
        for (name, run), style in zip(runs.items(), _STYLES):
            ax.plot(run.time, values[name][key], style, lw=1.0, label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_differences(reference: VehicleRun, other: VehicleRun, path: Path, title: str) -> None:
    """``other - reference`` for the six body quantities."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    ref, oth = body_quantities(reference), body_quantities(other)
    for ax, (key, label) in zip(axes.T.flat, BODY_QUANTITIES):
        unit = "mm" if key.startswith("com") else "deg"
        scale = 1e3 if unit == "mm" else 1.0
        ax.plot(reference.time, scale * (oth[key] - ref[key]), lw=0.9)
        ax.set_ylabel(f"diff {key} ({unit})")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
