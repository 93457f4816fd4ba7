"""Tune the default maneuver's steering on the prototype: ``python -m studies.tune_maneuver``.

A pure-pursuit driver (vehicle/driver.py) steers the Exudyn prototype through the ISO
3888-1 course; its rack history, sampled every ``--knot-spacing`` seconds inside the lane
change, becomes the rack knots of the maneuver file written to ``--write``. The torque
knots and the course position are taken from ``--maneuver``. The written file is the
open-loop input that ``python -m studies.prototype`` replays. ``--write`` is replaced
atomically (a temporary file beside it, then ``os.replace``) and checked before the run.
Exit code 2 on bad input or a failed run, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np

from studies.cli import finite_float, nonnegative_float, positive_float, run_main
from vehicle.driver import PurePursuitDriver, steer_per_rack
from vehicle.iso_course import body_corners, reference_path, cone_violation, iso3888_lanes
from vehicle.maneuver import DEFAULT_MANEUVER_FILE, load_maneuver
from vehicle.parameters import load_parameters
from vehicle.prototype import Prototype


def _knots_text(knots: list[tuple[float, float]], per_line: int = 4) -> str:
    items = [f"[{t:.3f}, {round(u, 6) + 0.0:.6f}]" for t, u in knots]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "knots = [\n    " + ",\n    ".join(lines) + ",\n]"


STUDY = "studies.tune_maneuver"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m studies.tune_maneuver", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=None)
    ap.add_argument("--maneuver", type=Path, default=DEFAULT_MANEUVER_FILE)
    ap.add_argument("--write", type=Path, default=None, help="maneuver file to write (default: print)")
    ap.add_argument("--t-start", type=nonnegative_float, default=12.5, help="driver takes over at this time, s")
    ap.add_argument("--t-stop", type=positive_float, default=19.5,
                    help="rack is returned to zero after this time, s")
    ap.add_argument("--preview", type=positive_float, default=0.45, help="preview time, s")
    ap.add_argument("--gain", type=positive_float, default=1.35, help="steering gain over pure pursuit")
    ap.add_argument("--offset", type=finite_float, default=3.5, help="lateral offset of the reference path, m")
    ap.add_argument("--knot-spacing", type=positive_float, default=0.05, help="time between rack knots, s")
    ap.add_argument("--dt", type=positive_float, default=1e-3, help="fixed time step, s (default 0.001)")
    return ap.parse_args(argv)


def _check_write(path: Path | None) -> None:
    """Refuse a ``--write`` that cannot be written, before the run."""
    if path is None:
        return
    if path.is_dir():
        raise ValueError(f"--write {str(path)!r} is a folder, not a maneuver file")
    parent = path.absolute().parent
    if not parent.is_dir():
        raise ValueError(f"--write {str(path)!r}: its folder {parent} does not exist")


def _replace_text(path: Path, text: str) -> None:
    """``path`` replaced by ``text`` atomically: a temporary file beside it, then ``os.replace``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.absolute().parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    _check_write(args.write)
    if not args.t_stop > args.t_start + 0.3:
        raise ValueError(f"--t-stop = {args.t_stop!r} s must be more than 0.3 s after --t-start = {args.t_start!r} s")
    params = load_parameters(args.params)
    maneuver = load_maneuver(args.maneuver)
    if maneuver.course_start_x_m is None:
        raise ValueError(f"--maneuver {str(args.maneuver)!r}: needs [course] start_x_m")
    start = maneuver.course_start_x_m
    driver = PurePursuitDriver(
        path=lambda x: reference_path(x, start, offset_m=args.offset),
        wheelbase_m=params.wheelbase_m,
        steer_per_rack_rad_per_m=steer_per_rack(params),
        t_start=args.t_start,
        preview_s=args.preview,
        gain=args.gain,
    )
    proto = Prototype(params, maneuver, args.dt, steering=driver)
    run = proto.simulate(args.t_stop)
    lanes = iso3888_lanes(start, params.overall_width_m)
    corners = body_corners(run.com, run.chassis_rotation, np.asarray(params.chassis.com_m),
                           params.overall_length_m, params.overall_width_m, params.front_overhang_m)
    viol = cone_violation(corners, lanes)
    for lane in lanes:
        inside = (corners[:, :, 0] >= lane.x_start) & (corners[:, :, 0] <= lane.x_end)
        excess = np.where(inside, np.abs(corners[:, :, 1] - lane.y_centre) - 0.5 * lane.width, -np.inf)
        print(f"  lane {lane.name}: min clearance {-excess.max():.3f} m")
    print(f"  final speed {3.6 * run.speed[-1]:.2f} km/h, peak |a_y| {np.abs(run.lateral_acceleration).max():.2f}")
    print(f"closed loop: max cone violation {viol.max():.4f} m, "
          f"peak rack {np.abs(run.rack).max() * 1e3:.2f} mm")

    t_cmd = np.array([t for t, _ in proto.commanded_rack])
    u_cmd = np.array([u for _, u in proto.commanded_rack])
    grid = np.arange(args.t_start, args.t_stop - 0.3 + 1e-9, args.knot_spacing)
    knots = [(0.0, 0.0)] + [(float(t), float(np.interp(t, t_cmd, u_cmd))) for t in grid]
    knots.append((args.t_stop, 0.0))
    text = args.maneuver.read_text()
    head, _, tail = text.partition("[rack_m]")
    rest = tail.split("\n[", 1)
    new = head + "[rack_m]\n" + _knots_text(knots) + "\n" + ("\n[" + rest[1] if len(rest) > 1 else "")
    if args.write is not None:
        _replace_text(args.write, new)
    return {"maneuver_text": new, "max_cone_violation_m": float(viol.max())}


def report(summary: dict, args: argparse.Namespace) -> None:
    """The new maneuver file, or where it was written."""
    print(summary["maneuver_text"] if args.write is None else f"wrote {args.write}")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
