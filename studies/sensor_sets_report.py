"""What :mod:`studies.sensor_sets` makes of its runs: the per-set summary, the aims, ``table.md``, figures."""

from __future__ import annotations

import numpy as np
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from observer.metrics import ErrorMetric, over_seeds  # noqa: E402
from studies.sensor_sets_runs import (  # noqa: E402
    SINGLE_TRACK_NOT_ESTIMATED, has_single_track, unobservable,
)
from vehicle.measurements import CORNERS, VEHICLE_QUANTITIES  # noqa: E402
from vehicle.run_plots import BODY_QUANTITIES  # noqa: E402

#: the aims of issue 9 for the esc set, noise on, the lane change (quantity, aim, comparison)
AIMS = {
    "sideslip_rms_deg": 0.1, "speed_rms_m_s": 0.05, "roll_rms_deg": 0.1,
    "wheel_load_rms_pct_static": 2.0, "sideslip_single_track_over_multibody": 3.0,
}
#: the maneuver the aims and the ``sets`` block are about
AIM_MANEUVER, AIM_SET = "iso3888", "esc"
#: units of the summary's quantities
UNITS = {**{q: u for q, (u, _) in VEHICLE_QUANTITIES.items()}, "wheel_load_pct_static": "% of the static load",
         "com_x": "m", "com_y": "m", "com_z": "m", "roll": "deg", "pitch": "deg", "yaw": "deg"}


def _stats(metrics: list[ErrorMetric], coverage: list[float] | None = None) -> dict:
    if any(m.rms is None for m in metrics):
        return {"rms_mean": None, "rms_spread": None, "max_mean": None, "max_spread": None, "n": len(metrics),
                "why": "no sample (sideslip: prototype speed never above the threshold)"}
    out = over_seeds(metrics)
    out["samples"] = int(metrics[0].n)
    if coverage is not None:
        cov = [c for c in coverage if np.isfinite(c)]
        out["coverage_2sigma_mean"] = float(np.mean(cov)) if cov else None
    return out


def set_summary(runs: list[dict], set_name: str) -> dict:
    """``{multibody: {...}, single_track: {...}, run_statistics: {...}}`` of one set on one maneuver
    over its seeds. Per-tire quantities: one entry per tire (fl, fr, rl, rr) and, for the
    lateral forces, per axle (the sum of its two tires); Fig. 4 quantities under ``fig4``."""
    out: dict = {}
    for est in ("multibody", "single_track"):
        if est == "single_track" and not has_single_track(set_name):
            continue
        per_seed = [r["errors"][est] for r in runs]
        cover = [r["coverage_2sigma"][est] for r in runs]
        block: dict = {}
        for q, first in per_seed[0].items():
            if q in ("fig4", "fig4_drift_at_end"):
                continue
            if isinstance(first, dict):
                block[q] = {}
                for part in first:
                    cov_key = f"{q}.{part}" if est == "single_track" else q
                    block[q][part] = _stats([s[q][part] for s in per_seed],
                                            [c.get(cov_key, np.nan) for c in cover] if q != "wheel_load_pct_static"
                                            else None)
            else:
                block[q] = _stats([s[q] for s in per_seed], [c.get(q, np.nan) for c in cover])
        if est == "multibody":
            block["fig4"] = {k: _stats([s["fig4"][k] for s in per_seed]) for k in per_seed[0]["fig4"]}
            for k in unobservable(set_name):
                drift = [s["fig4_drift_at_end"][k] for s in per_seed]
                block["fig4"][k] = {"observable": False, "error_at_end_mean": float(np.mean(drift)),
                                    "note": "dead reckoning: no sensor of the set sees the position on the "
                                            "road or the heading; not an error of the observer"}
        else:
            for q in SINGLE_TRACK_NOT_ESTIMATED:
                block[q] = {"estimated": False}
        out[est] = block
    stats = [r["statistics"] for r in runs]
    keys = ("cpu_time_s", "newton_iterations_per_step", "mean_nis_per_dof", "rejected_samples", "gate_rejections",
            "predict_only_steps", "limited_corrections", "notes")
    out["run_statistics"] = {k: float(np.mean([s[k] for s in stats])) for k in keys}
    if has_single_track(set_name):
        out["run_statistics"]["single_track_cpu_time_s"] = float(np.mean([s["single_track_cpu_time_s"]
                                                                         for s in stats]))
    return out


def aims(sets: dict, maneuver: str, t_end: float, full: bool, noise: bool, seeds: int) -> dict:
    """The aims block (issue 9) from ``sets`` of ``maneuver``: value and reached per aim."""
    conditions = {"set": AIM_SET, "maneuver": AIM_MANEUVER, "noise": True, "full_maneuver": True}
    if maneuver != AIM_MANEUVER or AIM_SET not in sets:
        return {"evaluated": False, "why": f"needs the {AIM_SET} set on the {AIM_MANEUVER} maneuver",
                "conditions": conditions}
    mb, st = sets[AIM_SET]["multibody"], sets[AIM_SET]["single_track"]
    wl = {c: mb["wheel_load_pct_static"][c]["rms_mean"] for c in CORNERS}
    worst = max(wl, key=lambda c: wl[c])
    ratio = st["sideslip_deg"]["rms_mean"] / mb["sideslip_deg"]["rms_mean"]
    values = {"sideslip_rms_deg": mb["sideslip_deg"]["rms_mean"], "speed_rms_m_s": mb["speed_m_s"]["rms_mean"],
              "roll_rms_deg": mb["roll_deg"]["rms_mean"], "wheel_load_rms_pct_static": wl[worst],
              "sideslip_single_track_over_multibody": ratio}
    out: dict = {"evaluated": True, "conditions": conditions,
                 "conditions_met": bool(noise and full), "noise": noise, "t_end_s": t_end, "seeds": seeds}
    for k, v in values.items():
        bigger = k == "sideslip_single_track_over_multibody"
        out[k] = {"aim": AIMS[k], "value": v, "reached": bool(v >= AIMS[k] if bigger else v <= AIMS[k]),
                  "compare": ">=" if bigger else "<="}
    out["wheel_load_rms_pct_static"]["tire"] = worst
    out["wheel_load_rms_pct_static"]["per_tire"] = wl
    return out


# ------------------------------------------------------------------------------ table.md
_ROWS = (("sideslip_deg", None, "sideslip (deg)"), ("speed_m_s", None, "speed (m/s)"),
         ("longitudinal_velocity_m_s", None, "v_x (m/s)"), ("lateral_velocity_m_s", None, "v_y (m/s)"),
         ("roll_deg", None, "roll (deg)"), ("pitch_deg", None, "pitch (deg)"),
         ("yaw_rate_deg_s", None, "yaw rate (deg/s)"),
         *((("wheel_load_pct_static", c, f"wheel load {c} (% static)") for c in CORNERS)),
         *((("longitudinal_force_N", c, f"F_x {c} (N)") for c in CORNERS)),
         *((("lateral_force_N", c, f"F_y {c} (N)") for c in CORNERS)),
         ("lateral_force_N", "front_axle", "F_y front axle (N)"), ("lateral_force_N", "rear_axle", "F_y rear axle (N)"),
         *((("fig4", k, f"Fig. 4 {k} ({UNITS[k]})") for k, _ in BODY_QUANTITIES)))


def _cell(entry: dict | None) -> str:
    if entry is None:
        return "-"
    if entry.get("estimated") is False:
        return "not estimated"
    if entry.get("observable") is False:
        return f"not observable (end: {entry['error_at_end_mean']:.3g})"
    if entry.get("rms_mean") is None:
        return "-"
    return f"{entry['rms_mean']:.3g} ± {entry['rms_spread']:.2g} ({entry['max_mean']:.3g})"


def table(summary: dict) -> str:
    """``table.md``: per maneuver, RMS (mean ± spread over seeds) and max error per quantity and estimator."""
    lines: list[str] = []
    for label, m in summary["maneuvers"].items():
        sets = m["sets"]
        cols = [(s, e) for s in sets for e in ("multibody", "single_track") if e in sets[s]]
        lines += [f"## {label} ({m['t_end_s']:g} s, {summary['parameters']['seeds']} seeds, "
                  f"{'noise' if summary['parameters']['noise'] else 'no noise'})", "",
                  "| quantity | " + " | ".join(f"{s}: {e.replace('_', '-')}" for s, e in cols) + " |",
                  "|---" * (len(cols) + 1) + "|"]
        for q, part, name in _ROWS:
            cells = []
            for s, e in cols:
                entry = sets[s][e].get(q)
                if entry is not None and part is not None:
                    entry = entry.get(part) if "estimated" not in entry else entry
                cells.append(_cell(entry))
            if any(c != "-" for c in cells):
                lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines += ["", "| run statistics (mean over seeds) | " + " | ".join(sets) + " |", "|---" * (len(sets) + 1) + "|"]
        for k in ("cpu_time_s", "newton_iterations_per_step", "mean_nis_per_dof", "rejected_samples",
                  "gate_rejections", "predict_only_steps", "limited_corrections"):
            lines.append(f"| {k} | " + " | ".join(f"{sets[s]['run_statistics'][k]:.3g}" for s in sets) + " |")
        lines.append("")
    a = summary["aims"]
    lines += ["## Aims (esc set, noise, lane change)", ""]
    if not a.get("evaluated"):
        lines.append(f"not evaluated: {a['why']}")
    else:
        if not a["conditions_met"]:
            lines.append(f"**conditions not met** (noise {a['noise']}, t_end {a['t_end_s']:g} s): indicative only")
            lines.append("")
        lines += ["| aim | value | reached |", "|---|---|---|"]
        for k, v in a.items():
            if isinstance(v, dict) and "aim" in v:
                reached = "yes" if v["reached"] else "no"
                lines.append(f"| {k} {v['compare']} {v['aim']:g} | {v['value']:.3g} | {reached} |")
    lines += ["", "Cells: RMS error, mean ± sample std over seeds (max |error|, mean over seeds). Every sample of "
              "the run, from rest; sideslip only where the prototype's speed exceeds "
              f"{summary['parameters']['sideslip_min_speed_m_s']:g} m/s. Wheel loads in % of the prototype's static "
              "load of the tire. The single-track EKF estimates axle lateral forces, compared with the sum of the "
              "axle's two tires; it has no roll, pitch, wheel loads, longitudinal forces nor position. Without GNSS "
              "(or the paper's position channels) CoM x, y and yaw are not observable: their error at the end is "
              "dead reckoning."]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ figures
def _window(time: np.ndarray, rack: np.ndarray, pad: float = 1.0) -> tuple[float, float]:
    """The steering part of the run (|rack| above 2 % of its peak), padded."""
    active = np.flatnonzero(np.abs(rack) > 0.02 * max(np.abs(rack).max(), 1e-12))
    if active.size == 0:
        return float(time[0]), float(time[-1])
    return max(float(time[0]), float(time[active[0]]) - pad), min(float(time[-1]), float(time[active[-1]]) + pad)


def traces_figure(tr: dict, model: dict | None, label: str, set_name: str):
    """Sideslip and lateral tire forces: prototype, model, multibody observer (2-sigma band), single-track."""
    fig, axes = plt.subplots(4, 2, figsize=(12, 11), sharex=True)
    t = tr["time"]
    lo, hi = _window(t, tr["rack_m"])
    ts = tr["multibody_std_time"]

    # the band only in the window and where the car moves (at rest the sideslip's std is unbounded)
    shown = (ts >= lo) & (ts <= hi) & (np.interp(ts, t, tr["truth"]["speed_m_s"]) > 1.0)

    def band(ax, values, std):
        mid = np.interp(ts, t, values)
        ax.fill_between(ts[shown], (mid - 2 * std)[shown], (mid + 2 * std)[shown], color="tab:blue", alpha=0.25,
                        lw=0, label="multibody ±2σ")

    ax = axes[0, 0]
    ax.plot(t, tr["truth"]["sideslip_deg"], "k", lw=1.2, label="prototype")
    if model is not None:
        ax.plot(model["time"], model["sideslip_deg"], color="0.55", lw=1, ls="--", label="model (+100 kg)")
    ax.plot(t, tr["multibody"]["sideslip_deg"], color="tab:blue", lw=1, label="multibody observer")
    band(ax, tr["multibody"]["sideslip_deg"], tr["multibody_std"]["sideslip_deg"])
    if "single_track" in tr:
        ax.plot(t, tr["single_track"]["sideslip_deg"], color="tab:orange", lw=1, label="single-track EKF")
    ax.set_ylabel("sideslip (deg)")
    ax.legend(fontsize=7)
    ax = axes[0, 1]
    moving = tr["truth"]["speed_m_s"] > 1.0
    ax.plot(t, np.where(moving, tr["multibody"]["sideslip_deg"] - tr["truth"]["sideslip_deg"], np.nan),
            color="tab:blue", lw=1, label="multibody")
    s2 = 2 * tr["multibody_std"]["sideslip_deg"][shown]
    ax.fill_between(ts[shown], -s2, s2, color="tab:blue", alpha=0.2, lw=0, label="multibody ±2σ")
    if "single_track" in tr:
        ax.plot(t, np.where(moving, tr["single_track"]["sideslip_deg"] - tr["truth"]["sideslip_deg"], np.nan),
                color="tab:orange", lw=1, label="single-track")
        s = tr["single_track_std"]["sideslip_deg"]
        s = np.where(moving & (t >= lo) & (t <= hi), s, np.nan)
        ax.plot(t, 2 * s, color="tab:orange", lw=0.6, ls=":", label="single-track ±2σ")
        ax.plot(t, -2 * s, color="tab:orange", lw=0.6, ls=":")
    ax.set_ylabel("sideslip error (deg), speed > 1 m/s")
    ax.legend(fontsize=7)
    for j, c in enumerate(CORNERS):
        ax = axes[1 + j // 2, j % 2]
        ax.plot(t, tr["truth"]["lateral_force_N"][:, j], "k", lw=1.2, label="prototype")
        if model is not None:
            ax.plot(model["time"], model["lateral_force_N"][:, j], color="0.55", lw=1, ls="--", label="model")
        ax.plot(t, tr["multibody"]["lateral_force_N"][:, j], color="tab:blue", lw=1, label="multibody")
        band(ax, tr["multibody"]["lateral_force_N"][:, j], tr["multibody_std"]["lateral_force_N"][:, j])
        ax.set_ylabel(f"F_y {c} (N)")
    for j, (axle, key, tires) in enumerate((("front", "lateral_force_front_axle_N", [0, 1]),
                                            ("rear", "lateral_force_rear_axle_N", [2, 3]))):
        ax = axes[3, j]
        ax.plot(t, tr["truth"]["lateral_force_N"][:, tires].sum(axis=1), "k", lw=1.2, label="prototype")
        if model is not None:
            ax.plot(model["time"], model["lateral_force_N"][:, tires].sum(axis=1), color="0.55", lw=1, ls="--",
                    label="model")
        ax.plot(t, tr["multibody"]["lateral_force_N"][:, tires].sum(axis=1), color="tab:blue", lw=1,
                label="multibody (sum of tires)")
        if "single_track" in tr:
            ax.plot(t, tr["single_track"][key], color="tab:orange", lw=1, label="single-track (axle)")
        ax.set_ylabel(f"F_y {axle} axle (N)")
        ax.legend(fontsize=7)
    inside = (t >= lo) & (t <= hi)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        ax.set_xlim(lo, hi)
        ys = [np.asarray(line.get_ydata(), float) for line in ax.get_lines()
              if len(line.get_xdata()) == len(t)]
        ys = np.concatenate([y[inside] for y in ys]) if ys else np.array([])
        ys = ys[np.isfinite(ys)]
        if ys.size:
            pad = 0.1 * max(float(ys.max() - ys.min()), 1e-9)
            ax.set_ylim(float(ys.min()) - pad, float(ys.max()) + pad)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{label}: set {set_name}, seed 0: prototype, model, multibody observer, single-track EKF")
    fig.tight_layout()
    return fig


_BARS = (("sideslip_deg", None), ("speed_m_s", None), ("lateral_velocity_m_s", None), ("roll_deg", None),
         ("pitch_deg", None), ("yaw_rate_deg_s", None), ("wheel_load_pct_static", "max"),
         ("lateral_force_N", "front_axle"), ("lateral_force_N", "rear_axle"))


def errors_figure(sets: dict, label: str):
    """RMS error per quantity and set, multibody vs single-track, error bars: spread over seeds."""
    fig, axes = plt.subplots(3, 3, figsize=(13, 9))
    names = list(sets)
    x = np.arange(len(names))
    for ax, (q, part) in zip(axes.ravel(), _BARS):
        for k, (est, color) in enumerate((("multibody", "tab:blue"), ("single_track", "tab:orange"))):
            vals, errs = [], []
            for s in names:
                e = sets[s].get(est, {}).get(q)
                if e is not None and "estimated" in e:
                    e = None
                if e is not None and part == "max":       # the worst tire
                    e = max((v for v in e.values() if v.get("rms_mean") is not None),
                            key=lambda v: v["rms_mean"], default=None)
                elif e is not None and part is not None:
                    e = e.get(part)
                ok = e is not None and e.get("rms_mean") is not None
                vals.append(e["rms_mean"] if ok else np.nan)
                errs.append(e["rms_spread"] if ok else 0.0)
            ax.bar(x + (k - 0.5) * 0.38, vals, 0.38, yerr=errs, color=color, capsize=3,
                   label=est.replace("_", "-"))
        title = q + ("" if part is None else " (worst tire)" if part == "max" else f" {part}")
        ax.set_title(f"{title} [{UNITS.get(q, '')}]", fontsize=9)
        ax.set_xticks(x, names, fontsize=8)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{label}: RMS error against the prototype (mean over seeds, bars: sample std)")
    fig.tight_layout()
    return fig
