"""Paired timing of two revisions: ``python -m studies.paired_timing --base REV``.

On a shared, noisy machine the benchmark's figures move with the load by more than a code
change of a few per cent does. This study resolves such a change: the observer of the
revision ``--base`` (its ``observer`` and ``vehicle`` packages copied beside the work
tree's, :mod:`studies.revision_copy`) and the work tree's run in one process on the same
samples, one update of each in turn (the order alternating from update to update), so
that the machine's drift falls on both alike within every pair.

Runs (``--runs``, default all):

* ``model``: the in-house model's run (``observer.car.simulate.simulate_model``'s steps,
  ``TrapezoidalIntegrator.advance`` in blocks of ``MODEL_BLOCK_STEPS``), one block of each
  in turn, each block timed (its ``latency`` figures are those of a block);
* ``paper``: the paper's observer on the prototype's exact channels (as ``studies.benchmark``);
* ``noisy``: the same on the channels with the Gaussian noise its filter assumes
  (:func:`studies.benchmark.noisy_paper_channels`, ``--seed``);
* ``esc``: the observer of the ``esc`` sensor set on the measured data of
  :func:`observer.car.observe.car_measurements` (``--seed``), its inputs from the
  steering sensor and the engine map, each revision with its own input conditioner.

Each update is timed as the benchmark times it: the wall-clock time of ``update`` (the
latency) and the CPU time of ``update`` with its deferred work (``run_deferred``). The
study reports, per run and revision, the CPU time and the latency's median, 99th
percentile and maximum, and the ratios new/base: of the CPU times (summed), and the
median of the per-update ratios of the latencies. It also reports how far the two estimates came apart
(``z, w`` and P, maximum over the run) and whether the counters agree, so that a change
meant to leave the results alone is seen to.

The base must have the work tree's interface (``observer.car.simulate.car_observer``, the
observers' ``update`` and ``run_deferred``); the samples and the prototype come from the
work tree. Writes ``--out`` (default ``results/paired_timing/``): ``summary.json`` and
``table.md``, with the command, both revisions and the date (:mod:`studies.outputs`).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from observer.car.observe import car_measurements
from observer.car.sensors import SENSOR_SETS
from observer.garbage_collection import collection_between_updates
from studies.benchmark import noisy_paper_channels
from studies.cli import positive_float, run_main
from studies.outputs import check_output_folder, study_output
from studies.prototype_cache import DEFAULT_CACHE, prototype_run
from studies.provenance import provenance, write_json
from studies.revision_copy import resolve_revision, revision_packages
from studies.sensor_sets_runs import OBSERVER_OPTIONS
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters

STUDY = "studies.paired_timing"
DEFAULT_OUT = Path("results/paired_timing")
OUTPUTS = ("summary.json", "table.md")
RUNS = ("model", "paper", "noisy", "esc")
#: the groups the esc set measures (studies.benchmark.esc_observer_run)
ESC_GROUPS = ("accelerometer", "gyro", "wheel_speed")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=f"python -m {STUDY}", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="the revision to time against the work tree (a commit, tag, HEAD~1)")
    ap.add_argument("--runs", nargs="+", choices=RUNS, default=list(RUNS), help="which observers (default all)")
    ap.add_argument("--t-end", type=positive_float, default=None, help="end of the runs, s (default: the maneuver's)")
    ap.add_argument("--seed", type=int, default=20261215, help="seed of the sensor noise (noisy, esc)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    return ap.parse_args(argv)


class Revision:
    """The modules of one revision that a paired run uses (the work tree's: ``packages`` None)."""

    def __init__(self, packages: dict[str, str] | None) -> None:
        names = packages or {"observer": "observer", "vehicle": "vehicle"}
        self.simulate = importlib.import_module(f"{names['observer']}.car.simulate")
        self.inputs = importlib.import_module(f"{names['observer']}.car.inputs")
        self.model = importlib.import_module(f"{names['observer']}.car.model")
        self.integrator = importlib.import_module(f"{names['observer']}.integrator")
        self.parameters = importlib.import_module(f"{names['vehicle']}.parameters")
        self.maneuver = importlib.import_module(f"{names['vehicle']}.maneuver")

    def model_parameters(self):
        """The model's parameters (+100 kg) as this revision loads them."""
        return self.parameters.load_parameters().with_extra_chassis_mass(self.parameters.MODEL_EXTRA_MASS_KG)


def paired_calls(subjects: tuple, count: int, calls: Callable[[int], tuple], after: Callable | None,
                 differences: Callable[[object, object], tuple[float, float]]) -> dict:
    """For k = 0..count-1, ``calls(k)``'s two calls (of the base's subject, then the new's;
    no arguments), one of each in turn, the order alternating from k to k: each call's
    latency, its CPU time with ``after(subject)`` (None: nothing after), and the largest
    ``differences(base, new)`` (state, covariance) over the run. Python's garbage
    collector is off in the calls (:func:`~observer.garbage_collection.collection_between_updates`):
    what is due is collected after both, in neither's time."""
    latency, cpu = np.zeros((2, count)), np.zeros((2, count))
    state_diff, p_diff = 0.0, 0.0
    clock, cpu_clock = time.perf_counter, time.process_time
    with threadpool_limits(limits=1, user_api="blas"), collection_between_updates() as garbage:
        for k in range(count):
            call = calls(k)
            for i in ((0, 1) if k % 2 else (1, 0)):
                start, start_cpu = clock(), cpu_clock()
                call[i]()
                latency[i, k] = clock() - start
                if after is not None:
                    after(subjects[i])
                cpu[i, k] = cpu_clock() - start_cpu
            state, covariance = differences(*subjects)
            state_diff, p_diff = max(state_diff, state), max(p_diff, covariance)
            garbage.collect_due()      # the garbage of both, in neither's time
    return {"latency_s": latency, "cpu_s": cpu, "max_state_difference": state_diff,
            "max_covariance_difference": p_diff, "counters_equal": subjects[0].counters == subjects[1].counters}


def paired_updates(observers: tuple, feed: Callable[[int], tuple], steps: int) -> dict:
    """Update both ``observers`` with ``feed(k) = (t, y, (u_base, u_new))`` for k = 1..steps,
    one of each in turn (:func:`paired_calls`; each update's CPU time with its deferred work)."""
    def calls(k: int) -> tuple:
        t, y, inputs = feed(k + 1)
        return tuple(functools.partial(obs.update, t, y, u) for obs, u in zip(observers, inputs))

    def differences(a, b) -> tuple[float, float]:
        return max(float(np.abs(a.z - b.z).max()), float(np.abs(a.w - b.w).max())), float(np.abs(a.p - b.p).max())

    return paired_calls(observers, steps, calls, lambda obs: obs.run_deferred(), differences)


def _paper_run(revisions: tuple[Revision, Revision], truth) -> dict:
    steps = len(truth.time) - 1
    observers = tuple(rev.simulate.car_observer(rev.model_parameters(), rev.maneuver.load_maneuver(), truth.dt,
                                                float(truth.time[0]))[1] for rev in revisions)
    return paired_updates(observers, lambda k: (float(truth.time[k]), truth.channels[k], (None, None)), steps)


def _model_run(revisions: tuple[Revision, Revision], steps: int) -> dict:
    """Both revisions' model runs from their static equilibrium, one block of steps of each in turn."""
    integrators, setters = [], []
    for rev in revisions:
        car = rev.model.build_car(rev.parameters.load_parameters(), compiled=True)
        maneuver = rev.maneuver.load_maneuver()
        car.inputs.set(rev.inputs.maneuver_inputs(maneuver, 0.0))
        z0 = rev.simulate.model_static_state(car)
        integrators.append(rev.integrator.TrapezoidalIntegrator(car.kinematics, z0, np.zeros(z0.size), 1e-3))

        def set_inputs(k: int, t: float, car=car, rev=rev, maneuver=maneuver) -> None:
            car.inputs.set(rev.inputs.maneuver_inputs(maneuver, k * 1e-3))

        setters.append(set_inputs)
    block = revisions[1].simulate.MODEL_BLOCK_STEPS

    def calls(k: int) -> tuple:
        size = min(block, steps - k * block)
        return tuple(functools.partial(integ.advance, size, s) for integ, s in zip(integrators, setters))

    def differences(a, b) -> tuple[float, float]:
        return max(float(np.abs(a.z - b.z).max()), float(np.abs(a.zd - b.zd).max())), 0.0

    return paired_calls(tuple(integrators), -(-steps // block), calls, None, differences)


def _esc_run(revisions: tuple[Revision, Revision], truth, seed: int) -> dict:
    model_params = revisions[1].model_parameters()
    meas = car_measurements(model_params, truth, ESC_GROUPS, np.random.default_rng(seed))
    sensors = SENSOR_SETS["esc"].measured
    samples, t = meas.samples(sensors), meas.time
    observers, conditioners = [], []
    for rev in revisions:
        cond = rev.inputs.InputConditioner(float(t[0]), float(meas.rack_m[0]), float(meas.rear_torque_N_m[0]))
        _, obs = rev.simulate.car_observer(rev.model_parameters(), None, truth.dt, float(t[0]), None, sensors=sensors,
                                           u0=cond.sample(), **OBSERVER_OPTIONS["esc"])
        observers.append(obs)
        conditioners.append(cond)

    def feed(k: int) -> tuple:
        rack, torque = float(meas.rack_m[k]), float(meas.rear_torque_N_m[k])
        return float(t[k]), samples(k), tuple(c.update(float(t[k]), rack, torque) for c in conditioners)

    return paired_updates(tuple(observers), feed, len(t) - 1)


def _figures(run: dict) -> dict:
    """A paired run's summary (module docstring)."""
    latency, cpu = run["latency_s"], run["cpu_s"]
    out = {}
    for i, name in enumerate(("base", "new")):
        out[name] = {"cpu_time_s": float(cpu[i].sum()), "latency_median_s": float(np.median(latency[i])),
                     "latency_p99_s": float(np.percentile(latency[i], 99)), "latency_max_s": float(latency[i].max())}
    out.update({
        "updates": int(latency.shape[1]),
        "cpu_ratio_new_to_base": float(cpu[1].sum() / cpu[0].sum()),
        "median_pairwise_ratio": float(np.median(latency[1] / latency[0])),
        "max_state_difference": run["max_state_difference"],
        "max_covariance_difference": run["max_covariance_difference"],
        "counters_equal": bool(run["counters_equal"]),
    })
    return out


def run_study(args: argparse.Namespace, argv: list[str] | None) -> dict:
    check_output_folder(args.out, STUDY, OUTPUTS)
    prov = provenance(STUDY, argv)
    base_commit = resolve_revision(args.base)
    revisions = (Revision(revision_packages(base_commit)), Revision(None))
    params, maneuver = load_parameters(), load_maneuver()
    truth, _ = prototype_run(params, maneuver, 1e-3, None, DEFAULT_CACHE)
    if args.t_end is not None:
        if not args.t_end >= 10 * truth.dt:
            raise ValueError(f"--t-end = {args.t_end!r} s must cover at least 10 steps")
        truth = truth.until(args.t_end)
    runs = {}
    for name in dict.fromkeys(args.runs):
        if name == "model":
            runs[name] = _figures(_model_run(revisions, len(truth.time) - 1))
        elif name == "esc":
            runs[name] = _figures(_esc_run(revisions, truth, args.seed))
        else:
            data = noisy_paper_channels(truth, args.seed) if name == "noisy" else truth
            runs[name] = _figures(_paper_run(revisions, data))
    summary = {"provenance": prov, "base_revision": base_commit, "simulated_time_s": float(truth.time[-1]),
               "seed": args.seed, "runs": runs}
    with study_output(args.out, STUDY, OUTPUTS) as tmp:
        write_json(tmp / "summary.json", summary)
        (tmp / "table.md").write_text(_table(summary), encoding="utf-8")
    return summary


def _table(summary: dict) -> str:
    prov = summary["provenance"]
    lines = [f"# Paired timing: {prov['git_revision'][:12]} (new) against {summary['base_revision'][:12]} (base)", "",
             f"`{prov['command']}`, {prov['date_utc']}; {summary['simulated_time_s']:.1f} s of the maneuver, "
             "one update of each revision in turn.", "",
             "| run | CPU base, s | CPU new, s | CPU new/base | median pairwise ratio | latency median base/new, ms "
             "| p99 base/new, ms | max abs diff z,w / P | counters equal |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in summary["runs"].items():
        b, n = r["base"], r["new"]
        lines.append(
            f"| {name} | {b['cpu_time_s']:.2f} | {n['cpu_time_s']:.2f} | {r['cpu_ratio_new_to_base']:.3f} "
            f"| {r['median_pairwise_ratio']:.3f} | {1e3 * b['latency_median_s']:.3f} / {1e3 * n['latency_median_s']:.3f} "
            f"| {1e3 * b['latency_p99_s']:.3f} / {1e3 * n['latency_p99_s']:.3f} "
            f"| {r['max_state_difference']:.1e} / {r['max_covariance_difference']:.1e} | {r['counters_equal']} |")
    return "\n".join(lines) + "\n"


def report(summary: dict, args: argparse.Namespace) -> None:
    for name, r in summary["runs"].items():
        print(f"{name}: CPU new/base {r['cpu_ratio_new_to_base']:.3f}, median pairwise {r['median_pairwise_ratio']:.3f}, "
              f"max diff {r['max_state_difference']:.1e}, counters equal {r['counters_equal']}")
    print(f"wrote {args.out}/")


def main(argv: list[str] | None = None) -> int:
    return run_main(STUDY, argv, parse_args, run_study, report)


if __name__ == "__main__":
    raise SystemExit(main())
