"""Cross-check: ``python -m studies.cross_check``.

The in-house model (natural coordinates, matrix-R, trapezoidal rule at position level)
against the Exudyn prototype, identical parameters and inputs, over the whole maneuver,
at several time steps (default 2, 1 and 0.5 ms) so that the differences are seen to
shrink with the step. The model starts from the prototype's static equilibrium (an
equilibrium of both: the road-plane position and yaw are neutral at rest).

Writes ``--out`` (default ``results/cross_check/``): ``channels.png`` and ``body.png``
(overlays at 1 ms, or the middle step), ``differences.png``, ``summary.json`` (max and
RMS difference per channel, CoM and Cardan differences per step, cost and counts, with
the command, revision, parameters and date), ``sensor_channels.md`` (the per-channel
sensor cross-check, below). ``--out`` must be a new or empty folder, or
one this study wrote (:mod:`studies.outputs`; the default folder of the repository may be
adopted while it holds only files of these names); it is checked before the runs.

Sensor cross-check (issue 9): for every sensor group of
:data:`vehicle.measurements.SENSOR_CHANNELS` that both runs carry (``VehicleRun.sensors``),
per channel, with ``p`` the prototype's channel, ``m`` the model's and ``e = m - p``::

    scale   = max(rms(p), floor(unit))        rms(x) = sqrt(mean(x^2)) over the samples
    max_rel = max|e| / scale
    rms_rel = rms(e) / scale

``floor`` (:data:`SENSOR_RMS_FLOOR`, by the channel's unit) keeps a channel that does not
move in the prototype (``rms(p)`` about zero, e.g. a lateral channel of a straight run)
from dividing by zero: its relative figures are then the absolute ones divided by the
floor, and ``floored`` says so; ``max_abs`` and ``rms_abs`` are reported beside them. The
figures are those of the finest step of ``--dts`` (``sensor_channels_dt``), in
``summary.json`` under ``sensor_channels.<channel>``; ``by_dt`` gives the largest
``max_rel`` of each step. A channel name carried by two groups (the suspension's ``d_*``
are paper channels too: the same quantity) is reported once, for the first group in
``SENSOR_CHANNELS`` order (``group``; ``also_in`` names the others).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from observer.car.model import build_car
from observer.car.simulate import simulate_model
from studies.cli import positive_float, run_main
from studies.outputs import check_output_folder, study_output
from studies.provenance import provenance, write_json
from vehicle.maneuver import load_maneuver
from vehicle.measurements import CHANNEL_UNITS, SENSOR_CHANNELS, SENSOR_UNITS
from vehicle.parameters import load_parameters
from vehicle.prototype import Prototype
from vehicle.run import SimulationError, VehicleRun
from vehicle.run_plots import plot_body_overlay, plot_channel_overlay, plot_differences

STUDY = "studies.cross_check"
DEFAULT_OUT = Path("results/cross_check")
#: every file the study may write into ``--out``
OUTPUTS = ("channels.png", "body.png", "differences.png", "summary.json", "sensor_channels.md")
#: floor of ``rms(prototype channel)`` in the relative sensor figures, by unit: about a
#: thousandth of what the default maneuver moves each kind of channel by (accelerations
#: of m/s^2, rates of 0.1 rad/s, positions of mm to m, velocities of 0.01-25 m/s), and far
#: above the round-off of a channel at rest
SENSOR_RMS_FLOOR: dict[str, float] = {
    "m/s^2": 1e-3, "rad/s": 1e-4, "m": 1e-6, "m/s": 1e-5, "rad": 1e-6, "-": 1e-6,
}


def _channel_unit(group: str, channel: str) -> str:
    """Unit of a sensor channel: the group's, the paper channels' own for ``paper``."""
    return CHANNEL_UNITS[channel] if group == "paper" else SENSOR_UNITS[group]


def differences(prototype: VehicleRun, model: VehicleRun) -> dict:
    """Max and RMS differences: channels, CoM (Euclidean, m), Cardan angles (deg)."""
    if prototype.channels.shape != model.channels.shape:
        raise SimulationError("runs of different lengths cannot be compared")
    diff = model.channels - prototype.channels
    channels = {
        name: {"max": float(np.abs(diff[:, k]).max()), "rms": float(np.sqrt(np.mean(diff[:, k] ** 2)))}
        for k, name in enumerate(prototype.channel_names)
    }
    com = np.linalg.norm(model.com - prototype.com, axis=1)
    cardan = np.degrees(np.abs(model.cardan - prototype.cardan))
    return {
        "com_max_diff_m": float(com.max()),
        "com_rms_diff_m": float(np.sqrt(np.mean(com**2))),
        "cardan_max_diff_deg": float(cardan.max()),
        "cardan_max_diff_deg_each": dict(zip(("roll", "pitch", "yaw"), map(float, cardan.max(axis=0)))),
        "channels": channels,
    }


def sensor_differences(prototype: VehicleRun, model: VehicleRun) -> dict[str, dict]:
    """Per-channel sensor cross-check of the groups both runs carry (module docstring).

    Returns
    -------
    dict
        Channel name -> ``{group, also_in, unit, prototype_rms, floored, max_abs,
        rms_abs, max_rel, rms_rel}``, channels in ``SENSOR_CHANNELS`` order; empty when
        the runs share no sensor group.

    Raises
    ------
    SimulationError
        If a shared group has different shapes in the two runs (names the group).
    """
    out: dict[str, dict] = {}
    for group, names in SENSOR_CHANNELS.items():
        if group not in prototype.sensors or group not in model.sensors:
            continue
        p, m = np.asarray(prototype.sensors[group]), np.asarray(model.sensors[group])
        if p.shape != m.shape:
            raise SimulationError(f"sensor group {group!r}: prototype {p.shape} and model {m.shape} "
                                  "cannot be compared")
        e = m - p
        for k, name in enumerate(names):
            if name in out:
                out[name]["also_in"].append(group)
                continue
            unit = _channel_unit(group, name)
            rms_p = float(np.sqrt(np.mean(p[:, k] ** 2)))
            floor = SENSOR_RMS_FLOOR[unit]
            scale = max(rms_p, floor)
            max_abs = float(np.abs(e[:, k]).max())
            rms_abs = float(np.sqrt(np.mean(e[:, k] ** 2)))
            out[name] = {
                "group": group, "also_in": [], "unit": unit, "prototype_rms": rms_p, "floored": rms_p < floor,
                "max_abs": max_abs, "rms_abs": rms_abs, "max_rel": max_abs / scale, "rms_rel": rms_abs / scale,
            }
    return out


def sensor_table(sensor_channels: dict[str, dict], dt: float) -> str:
    """Markdown table of :func:`sensor_differences` at step ``dt`` (``sensor_channels.md``)."""
    floors = ", ".join(f"{unit}: {value:g}" for unit, value in SENSOR_RMS_FLOOR.items())
    lines = [
        "# Sensor channels: in-house model against the Exudyn prototype",
        "",
        f"dt = {dt * 1e3:g} ms; p: prototype, m: model. max_rel = max|m - p| / scale, "
        f"rms_rel = rms(m - p) / scale, scale = max(rms(p), floor), floor by unit: {floors} "
        "(* marks a channel whose rms(p) is below its floor).",
        "",
    ]
    if not sensor_channels:
        lines.append("No sensor group is carried by both runs.")
        return "\n".join(lines) + "\n"
    lines += ["| group | channel | unit | rms(p) | max abs | rms abs | max_rel | rms_rel |",
              "|---|---|---|---:|---:|---:|---:|---:|"]
    for name, d in sensor_channels.items():
        star = " *" if d["floored"] else ""
        lines.append(f"| {d['group']} | {name}{star} | {d['unit']} | {d['prototype_rms']:.4g} | "
                     f"{d['max_abs']:.3g} | {d['rms_abs']:.3g} | {d['max_rel']:.3g} | {d['rms_rel']:.3g} |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.cross_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None, help="parameter file")
    ap.add_argument("--maneuver", type=Path, default=None, help="maneuver file")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    ap.add_argument("--t-end", type=positive_float, default=None, help="end time, s (default: the maneuver's)")
    ap.add_argument("--dts", type=positive_float, nargs="+", default=[0.002, 0.001, 0.0005],
                    help="time steps, s (default 0.002 0.001 0.0005)")
    return ap.parse_args(argv)


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    check_output_folder(args.out, STUDY, OUTPUTS)
    prov = provenance(STUDY, argv)  # the code as it is when the run starts
    params = load_parameters(args.params)
    maneuver = load_maneuver(args.maneuver)
    for dt in args.dts:
        if not (np.isfinite(dt) and 0.0 < dt <= 0.01):
            raise ValueError(f"--dts: time step dt = {dt!r} s must be in (0, 0.01]")
    car = build_car(params)
    by_dt, runs = [], {}
    for dt in sorted(args.dts, reverse=True):
        proto = Prototype(params, maneuver, dt).simulate(args.t_end)
        model = simulate_model(params, maneuver, dt, args.t_end, z0=proto.channels[0])
        d = differences(proto, model)
        sensors = sensor_differences(proto, model)
        by_dt.append({
            "dt": dt, "com_max_diff_m": d["com_max_diff_m"], "cardan_max_diff_deg": d["cardan_max_diff_deg"],
            "prototype_cpu_time_s": proto.cpu_time_s, "model_cpu_time_s": model.cpu_time_s,
            "prototype_newton_iterations": proto.newton_iterations, "model_newton_iterations": model.newton_iterations,
            "steps": model.steps,
            "sensor_max_rel": max((x["max_rel"] for x in sensors.values()), default=None),
            "details": d, "sensor_details": sensors,
        })
        runs[dt] = (proto, model)
        print(f"dt = {dt * 1e3:g} ms: CoM {d['com_max_diff_m'] * 1e3:.3f} mm, Cardan {d['cardan_max_diff_deg']:.4f} deg, "
              f"CPU prototype {proto.cpu_time_s:.1f} s, model {model.cpu_time_s:.1f} s", flush=True)
    main_dt = 0.001 if 0.001 in runs else sorted(runs)[len(runs) // 2]
    main = next(x for x in by_dt if x["dt"] == main_dt)
    finest = min(by_dt, key=lambda x: x["dt"])
    summary = {
        "provenance": prov,
        "parameters": {"file": params.source, "name": params.name},
        "maneuver": {"file": maneuver.source, "name": maneuver.name},
        "reference_dt": main_dt,
        "com_max_diff_m": main["com_max_diff_m"],
        "cardan_max_diff_deg": main["cardan_max_diff_deg"],
        "targets": {"com_max_diff_m": 0.01, "cardan_max_diff_deg": 0.05},
        "channels": main["details"]["channels"],
        "cardan_max_diff_deg_each": main["details"]["cardan_max_diff_deg_each"],
        "by_dt": [{k: v for k, v in x.items() if k not in ("details", "sensor_details")} for x in by_dt],
        "sensor_channels_dt": finest["dt"],
        "sensor_rms_floor": SENSOR_RMS_FLOOR,
        "sensor_channels": finest["sensor_details"],
        "model_size": {
            "variables": car.system.n, "constraints": car.system.constraint_count,
            "redundant_constraints": car.kinematics.redundant, "independent_coordinates": car.kinematics.n_independent,
            "paper": {"variables": 215, "constraints": 208},
        },
    }
    proto, model = runs[main_dt]
    with study_output(args.out, STUDY, OUTPUTS) as tmp:
        labels = {"prototype (Exudyn)": proto, "model (in-house)": model}
        plot_channel_overlay(labels, tmp / "channels.png")
        plot_body_overlay(labels, tmp / "body.png", title=f"prototype vs in-house model, dt = {main_dt * 1e3:g} ms")
        plot_differences(proto, model, tmp / "differences.png",
                         title=f"in-house model minus prototype, dt = {main_dt * 1e3:g} ms")
        write_json(tmp / "summary.json", summary)
        (tmp / "sensor_channels.md").write_text(sensor_table(summary["sensor_channels"], finest["dt"]))
    return summary


def report(summary: dict, args: argparse.Namespace) -> None:
    """What the study prints when it has written its results."""
    print(f"at {summary['reference_dt'] * 1e3:g} ms: CoM max diff {summary['com_max_diff_m'] * 1e3:.3f} mm, "
          f"Cardan max diff {summary['cardan_max_diff_deg']:.4f} deg; wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
