"""One observer run as data: estimates, covariance, innovations, NIS, rejections, virtual sensors.

:func:`run_observer` feeds a recorded stream of samples (and inputs) through any observer
with the online interface (:class:`~observer.filters.filter_interface.StateObserver`) and
keeps, per update, what its :class:`~observer.filters.filter_interface.Estimate` says;
:class:`ObserverRun` holds it, plots and exports itself (as python-control's
``TimeResponseData``). Channel columns are those of every sensor of the observer, in its
order; a channel without a sample at an instant is NaN in the innovations.

Per update ``k`` (``nu`` the innovation of a present channel, ``S`` its covariance)::

    standardized[k, j] = nu_j / sqrt(S_jj)             NaN where channel j had no sample
    nis[k]             = nu_A^T S_AA^{-1} nu_A          over the accepted channels A
    nis_dof[k]         = |A|

For a consistent filter, ``nis`` is chi-square with ``nis_dof`` degrees of freedom and
the standardized innovations have unit variance (:meth:`ObserverRun.consistency`).
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from observer.filters.filter_interface import Estimate
from observer.garbage_collection import collection_between_updates


@dataclass(frozen=True)
class ObserverRun:
    """An observer's run: one row per instant (the start, then every update)."""

    time: np.ndarray                       # (N,)
    z: np.ndarray                          # (N, n_i)
    w: np.ndarray                          # (N, n_i)
    state_std: np.ndarray                  # (N, state size) sqrt(diag P): z, w, then parameters
    channel_names: tuple[str, ...]         # every sensor channel of the observer
    standardized_innovation: np.ndarray    # (N, m), NaN without a sample
    rejected: np.ndarray                   # (N, m) bool: present but not used (gate, non-finite)
    nis: np.ndarray                        # (N,), NaN without any accepted channel
    nis_dof: np.ndarray                    # (N,) int
    predict_only: np.ndarray               # (N,) bool
    newton_iterations: np.ndarray          # (N,) int
    correction_scale: np.ndarray           # (N,) 1 unless the correction was limited
    notes: tuple[tuple[float, str], ...]   # (t, note) of every update that had one
    counters: dict[str, int]
    cpu_time_s: float
    wall_time_s: float
    virtual: dict[str, np.ndarray] = field(default_factory=dict)       # name -> (N,) or (N, k)
    virtual_std_time: np.ndarray | None = None                         # (M,)
    virtual_std: dict[str, np.ndarray] = field(default_factory=dict)   # name -> (M,) or (M, k)
    motion: Any = None                                                 # a VehicleRun of the estimate, if recorded
    update_wall_time_s: np.ndarray | None = None                       # (N,) latency of each update, NaN at the start
    deferred_wall_time_s: np.ndarray | None = None                     # (N,) its deferred work after it (run_deferred)

    def __post_init__(self) -> None:
        n = len(self.time)
        for name in ("z", "w", "state_std", "standardized_innovation", "rejected", "nis", "nis_dof",
                     "predict_only", "newton_iterations", "correction_scale"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"ObserverRun.{name} has {len(getattr(self, name))} rows, time has {n}")
        if self.standardized_innovation.shape[1] != len(self.channel_names):
            raise ValueError(f"{self.standardized_innovation.shape[1]} innovation columns for "
                             f"{len(self.channel_names)} channel names")

    # ------------------------------------------------------------------ summaries
    def consistency(self) -> dict[str, float]:
        """Filter consistency: mean NIS per degree of freedom (1 for a consistent filter),
        the variance of the standardized innovations per channel, rejections and retries."""
        used = self.nis_dof > 0
        var = {name: float(np.nanmean(col**2)) if np.any(np.isfinite(col)) else float("nan")
               for name, col in zip(self.channel_names, self.standardized_innovation.T)}
        return {
            "mean_nis_per_dof": float(np.sum(self.nis[used]) / np.sum(self.nis_dof[used])) if used.any() else float("nan"),
            "standardized_innovation_variance": var,
            "rejected_samples": int(self.rejected.sum()),
            "predict_only_steps": int(self.predict_only[1:].sum()),
            "limited_corrections": int(np.sum(self.correction_scale < 1.0)),
            "newton_iterations_per_step": float(np.mean(self.newton_iterations[1:])) if len(self.time) > 1 else 0.0,
        }

    def rejected_channels(self) -> dict[str, int]:
        """How many samples of each channel were present but not used."""
        return {name: int(n) for name, n in zip(self.channel_names, self.rejected.sum(axis=0)) if n}

    # ------------------------------------------------------------------ export
    def save_npz(self, path: str | Path) -> None:
        """Every array, the channel names and the counters into one ``.npz``."""
        data: dict[str, Any] = {name: getattr(self, name) for name in (
            "time", "z", "w", "state_std", "standardized_innovation", "rejected", "nis", "nis_dof",
            "predict_only", "newton_iterations", "correction_scale")}
        data["channel_names"] = np.asarray(self.channel_names)
        if self.update_wall_time_s is not None:
            data["update_wall_time_s"] = self.update_wall_time_s
        for name, v in self.virtual.items():
            data[f"virtual__{name}"] = v
        if self.virtual_std_time is not None:
            data["virtual_std_time"] = self.virtual_std_time
            for name, v in self.virtual_std.items():
                data[f"virtual_std__{name}"] = v
        data["counters"] = np.asarray([f"{k}={v}" for k, v in self.counters.items()])
        np.savez_compressed(path, **data)

    # ------------------------------------------------------------------ plots
    def plot_virtual(self, ax, name: str, index: int | None = None, truth: tuple[np.ndarray, np.ndarray] | None = None,
                     label: str = "observer", sigmas: float = 2.0, **style) -> None:
        """A virtual sensor against time, with a ``sigmas``-band from its standard deviation
        and, optionally, the truth ``(time, values)``."""
        values = self.virtual[name] if index is None else self.virtual[name][:, index]
        line, = ax.plot(self.time, values, label=label, **style)
        if self.virtual_std_time is not None and name in self.virtual_std:
            std = self.virtual_std[name] if index is None else self.virtual_std[name][:, index]
            mid = np.interp(self.virtual_std_time, self.time, values)
            ax.fill_between(self.virtual_std_time, mid - sigmas * std, mid + sigmas * std, color=line.get_color(),
                            alpha=0.2, linewidth=0)
        if truth is not None:
            ax.plot(truth[0], truth[1], "k--", linewidth=0.8, label="prototype")

    def plot_innovations(self, ax, names: Sequence[str] | None = None) -> None:
        """Standardized innovations of some channels against time."""
        for name in names or self.channel_names:
            j = self.channel_names.index(name)
            ax.plot(self.time, self.standardized_innovation[:, j], ".", markersize=1, label=name)
        ax.set_ylabel("standardized innovation")


@dataclass
class _Collector:
    """Rows of an ObserverRun, filled estimate by estimate."""

    channel_names: tuple[str, ...]
    n: int
    ni: int
    state_size: int
    rows: dict[str, np.ndarray] = field(init=False)
    notes: list[tuple[float, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        n, ni, m = self.n, self.ni, len(self.channel_names)
        self.rows = {
            "time": np.empty(n), "z": np.empty((n, ni)), "w": np.empty((n, ni)), "state_std": np.empty((n, self.state_size)),
            "standardized_innovation": np.full((n, m), np.nan), "rejected": np.zeros((n, m), dtype=bool),
            "nis": np.full(n, np.nan), "nis_dof": np.zeros(n, dtype=int), "predict_only": np.zeros(n, dtype=bool),
            "newton_iterations": np.zeros(n, dtype=int), "correction_scale": np.ones(n),
        }
        self._column = {name: j for j, name in enumerate(self.channel_names)}

    def start(self, t: float, z: np.ndarray, w: np.ndarray, p: np.ndarray) -> None:
        r = self.rows
        r["time"][0], r["z"][0], r["w"][0], r["state_std"][0] = t, z, w, np.sqrt(np.diag(p))

    def add(self, k: int, est: Estimate) -> None:
        r = self.rows
        r["time"][k], r["z"][k], r["w"][k] = est.t, est.z, est.w
        r["state_std"][k] = np.sqrt(np.maximum(np.diag(est.p), 0.0))
        r["predict_only"][k], r["newton_iterations"][k] = est.predict_only, est.newton_iterations
        r["correction_scale"][k] = est.correction_scale
        for rej in est.rejected:
            r["rejected"][k, self._column[rej.name]] = True
        innov = est.innovation
        if innov is not None:
            cols = [self._column[innov.names[i]] for i in innov.channels]
            r["standardized_innovation"][k, cols] = innov.standardized
            if innov.dof:
                r["nis"][k], r["nis_dof"][k] = innov.nis, innov.dof
        for note in est.notes:
            self.notes.append((float(est.t), note))


def run_observer(
    observer,
    times: np.ndarray,
    samples: Callable[[int], Mapping[str, np.ndarray] | np.ndarray | None],
    inputs: Callable[[int], Any] | None = None,
    on_update: Callable[[int, Estimate], None] | None = None,
    channel_names: Sequence[str] | None = None,
) -> ObserverRun:
    """Feed ``samples(k)`` (and ``inputs(k)``) at ``times[k]``, k = 1, 2, ..., through ``observer.update``.

    Parameters
    ----------
    observer
        Any observer with the online interface, at ``times[0]``.
    times
        ``(N,)`` the start and the update instants.
    samples, inputs
        The sample and the inputs of instant k (``inputs`` None: ``u = None``).
    on_update
        Called after every update with k and the estimate (a recorder of the motion or
        of virtual sensors).
    channel_names
        Columns of the innovations (default: every channel of ``observer.sensors``).

    After ``on_update``, the loop makes the work the update left for later
    (``observer.run_deferred()``, as an online loop does before the next sample) and the
    garbage collection that is due (the collector is out of the updates meanwhile:
    :func:`~observer.garbage_collection.collection_between_updates`).

    The run's ``cpu_time_s`` and ``wall_time_s`` are those of the updates with their
    samples and inputs and of their deferred work (what an online user pays), not of the
    recording or ``on_update``; ``update_wall_time_s`` holds each update's wall-clock time
    (its latency: sample in, estimate out), ``deferred_wall_time_s`` that of its deferred work
    and collection.
    """
    times = np.asarray(times, dtype=float)
    if channel_names is None:
        channel_names = tuple(c for s in observer.sensors.values() for c in s.info.channels)
    rec = _Collector(tuple(channel_names), len(times), len(observer.z), observer.p.shape[0])
    rec.start(float(times[0]), observer.z, observer.w, observer.p)
    cpu = 0.0     # timed: the samples, inputs and updates, not the recording
    latency, deferred = np.full(len(times), np.nan), np.full(len(times), np.nan)
    with collection_between_updates() as garbage:
        for k in range(1, len(times)):
            cpu0, wall0 = _time.process_time(), _time.perf_counter()
            est = observer.update(float(times[k]), samples(k), None if inputs is None else inputs(k))
            cpu, latency[k] = cpu + _time.process_time() - cpu0, _time.perf_counter() - wall0
            rec.add(k, est)
            if on_update is not None:
                on_update(k, est)
            cpu0, wall0 = _time.process_time(), _time.perf_counter()
            observer.run_deferred()
            garbage.collect_due()
            cpu, deferred[k] = cpu + _time.process_time() - cpu0, _time.perf_counter() - wall0
    return ObserverRun(**rec.rows, channel_names=tuple(channel_names), notes=tuple(rec.notes),
                       counters=dict(observer.counters), cpu_time_s=cpu,
                       wall_time_s=float(np.sum(latency[1:]) + np.sum(deferred[1:])),
                       update_wall_time_s=latency, deferred_wall_time_s=deferred)


def samples_from_arrays(values: Mapping[str, np.ndarray], sampled: Mapping[str, np.ndarray] | None = None,
                        groups: Iterable[str] | None = None) -> Callable[[int], dict[str, np.ndarray]]:
    """``samples(k)`` from per-sensor ``(N, k)`` arrays: the sensors sampled at row k.

    ``sampled[g][k]`` says whether sensor g sampled at row k (default: a row with any
    finite value); NaN channels of a sampled row are kept (missing channels).
    """
    groups = tuple(values if groups is None else groups)
    masks = {g: (np.asarray(sampled[g], bool) if sampled is not None else np.any(np.isfinite(values[g]), axis=1))
             for g in groups}

    def sample(k: int) -> dict[str, np.ndarray]:
        return {g: values[g][k] for g in groups if masks[g][k]}

    return sample
