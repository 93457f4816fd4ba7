"""Errors of a run against a reference: one definition for every study.

:func:`error_metrics` compares an estimate with the truth, quantity by quantity, and
returns an :class:`ErrorMetric` per quantity; :func:`over_seeds` summarizes the metrics
of one quantity over several seeds. Generic: arrays and names, nothing of the car.

With ``d = estimate - truth`` over the samples kept (the time window, and the finite
values of the estimate if ``nan="omit"``), ``n`` of them::

    rms     = sqrt(sum(d**2) / n)
    max_abs = max(|d|)
    mean    = sum(d) / n

A quantity is an array ``(N,)`` or ``(N, k)`` (N samples, k columns); an ``(N, k)``
quantity is pooled: its ``N k`` values enter one metric (``n = N k``). To have one metric
per column, name the columns (``names=``, see :func:`error_metrics`).

What happens to bad values (NaN must never reach a result without being asked for):

* a non-finite value (NaN, +-inf) in the estimate raises :class:`ValueError` naming the
  quantity, the time (or the sample index without ``time``) and the column, unless
  ``nan="omit"``: then each non-finite value of the estimate is left out, and ``n``
  counts the values kept; with none kept, ``rms``, ``max_abs`` and ``mean`` are None;
* a non-finite value in the truth always raises (the reference is never incomplete);
* so does a shape mismatch (the message names the quantity and both shapes), a time
  array of another length, and a window holding no sample.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, Union

import numpy as np
from numpy.typing import ArrayLike

#: what :func:`error_metrics` does with a non-finite value in the estimate
NanPolicy = Literal["raise", "omit"]
#: one quantity (``(N,)`` or ``(N, k)``) or several, by name
Values = Union[ArrayLike, Mapping[str, ArrayLike]]
#: the name of the only quantity of an unnamed array
DEFAULT_NAME = "value"


@dataclass(frozen=True)
class ErrorMetric:
    """The error of one quantity: ``d = estimate - truth`` over ``n`` values.

    Attributes
    ----------
    name
        The quantity.
    rms
        ``sqrt(sum(d**2) / n)``; None if ``n == 0``.
    max_abs
        ``max(|d|)`` (never negative); None if ``n == 0``.
    mean
        ``sum(d) / n``, the bias, signed; None if ``n == 0``.
    n
        Number of values of ``d`` (samples times columns) that entered the figures.
    """

    name: str
    rms: float | None
    max_abs: float | None
    mean: float | None
    n: int

    def as_dict(self) -> dict[str, float | int | None]:
        """``{"rms", "max_abs", "mean", "n"}`` (JSON-ready; the name is the caller's key)."""
        return {"rms": self.rms, "max_abs": self.max_abs, "mean": self.mean, "n": self.n}


def _quantities(estimate: Values, truth: Values,
                names: str | Sequence[str] | None) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The (name, estimate, truth) of every quantity asked for; shapes checked."""
    if isinstance(estimate, Mapping) or isinstance(truth, Mapping):
        if not (isinstance(estimate, Mapping) and isinstance(truth, Mapping)):
            raise TypeError(f"estimate and truth must both be mappings or both arrays, got "
                            f"{type(estimate).__name__} and {type(truth).__name__}")
        keys = list(estimate) if names is None else [names] if isinstance(names, str) else list(names)
        for key in keys:
            if key not in estimate:
                raise KeyError(f"quantity {key!r} is not in the estimate (it has {sorted(estimate)})")
            if key not in truth:
                raise KeyError(f"quantity {key!r} of the estimate is not in the truth (it has {sorted(truth)})")
        pairs = [(str(k), np.asarray(estimate[k], dtype=float), np.asarray(truth[k], dtype=float)) for k in keys]
    else:
        e, t = np.asarray(estimate, dtype=float), np.asarray(truth, dtype=float)
        label = DEFAULT_NAME if names is None else names if isinstance(names, str) else ", ".join(names)
        if e.shape != t.shape:
            raise ValueError(f"quantity {label!r}: estimate of shape {e.shape}, truth of shape {t.shape}")
        if names is None or isinstance(names, str):
            pairs = [(label, e, t)]
        else:
            cols = list(names)
            if e.ndim == 1 and len(cols) == 1:
                pairs = [(str(cols[0]), e, t)]
            elif e.ndim == 2 and e.shape[1] == len(cols):
                pairs = [(str(c), e[:, j], t[:, j]) for j, c in enumerate(cols)]
            else:
                raise ValueError(f"{len(cols)} names {cols} for an estimate of shape {e.shape}: "
                                 "one name per column of an (N, k) array")
    for name, e, t in pairs:
        if e.shape != t.shape:
            raise ValueError(f"quantity {name!r}: estimate of shape {e.shape}, truth of shape {t.shape}")
        if e.ndim not in (1, 2) or e.shape[0] == 0:
            raise ValueError(f"quantity {name!r}: shape {e.shape}, expected (N,) or (N, k) with N >= 1")
    return pairs


def _where(index: tuple[int, ...], time: np.ndarray | None) -> str:
    """``at t = ... s (sample i, column j)`` for an error message."""
    at = f"sample {index[0]}" + (f", column {index[1]}" if len(index) > 1 else "")
    return f"at t = {float(time[index[0]])!r} s ({at})" if time is not None else f"at {at}"


def error_metrics(estimate: Values, truth: Values, time: ArrayLike | None = None, *,
                  since_s: float | None = None, until_s: float | None = None,
                  names: str | Sequence[str] | None = None,
                  nan: NanPolicy = "raise") -> dict[str, ErrorMetric]:
    """RMS, largest absolute and mean error of ``estimate`` against ``truth``, per quantity.

    With ``d = estimate - truth`` over the ``n`` values kept: ``rms = sqrt(sum(d**2) / n)``,
    ``max_abs = max(|d|)``, ``mean = sum(d) / n``.

    Parameters
    ----------
    estimate, truth
        Either arrays ``(N,)`` or ``(N, k)`` of the same shape, or mappings name -> such
        an array. Mappings: the result has the estimate's keys in its order (or ``names``),
        each of which must be in ``truth``, else :class:`KeyError` naming it; keys of
        ``truth`` that the estimate lacks are ignored (the reference may hold more).
        An array or a mapping's value of shape ``(N, k)`` is one quantity, its ``N k``
        values pooled, unless split by ``names``.
    time
        ``(N,)`` sample times, s; needed for a window, and then named in the error messages.
    since_s, until_s
        The window: the samples with ``since_s <= time <= until_s`` (both ends kept; either
        may be None, open). E.g. the second half of a run: ``since_s=time[len(time) // 2]``.
    names
        Arrays: None, one quantity named ``"value"``; a string, one quantity of that name;
        a sequence of k names, one quantity per column of an ``(N, k)`` array (one name for
        an ``(N,)`` array). Mappings: the keys to compare, in this order (default: all the
        estimate's).
    nan
        ``"raise"`` (default): a non-finite value of the estimate in the window raises
        :class:`ValueError` naming the quantity, the time and the column. ``"omit"``: each
        non-finite value of the estimate is left out (a run that ended early); with none
        kept the figures are None and ``n`` is 0. A non-finite truth always raises.

    Returns
    -------
    dict
        Quantity name -> :class:`ErrorMetric`.

    Raises
    ------
    ValueError
        Shapes that differ (naming the quantity and both shapes), a ``time`` of another
        length, a window without ``time`` or without a sample, a non-finite time, truth or
        (``nan="raise"``) estimate, an unknown ``nan`` policy.
    KeyError
        A quantity asked for that the estimate or the truth lacks.
    TypeError
        A mapping compared with an array.
    """
    if nan not in ("raise", "omit"):
        raise ValueError(f"nan = {nan!r}: expected 'raise' or 'omit'")
    pairs = _quantities(estimate, truth, names)
    t = None if time is None else np.asarray(time, dtype=float)
    if t is None and (since_s is not None or until_s is not None):
        raise ValueError(f"a window (since_s = {since_s!r}, until_s = {until_s!r}) needs the sample times")
    if t is not None and not np.all(np.isfinite(t)):
        raise ValueError(f"time is not finite at sample {int(np.flatnonzero(~np.isfinite(t))[0])}")
    for bound, label in ((since_s, "since_s"), (until_s, "until_s")):
        if bound is not None and not np.isfinite(bound):
            raise ValueError(f"{label} = {bound!r} s must be finite (or None)")
    if since_s is not None and until_s is not None and since_s > until_s:
        raise ValueError(f"since_s = {since_s!r} s is after until_s = {until_s!r} s")
    out: dict[str, ErrorMetric] = {}
    for name, e, r in pairs:
        if t is not None and t.shape != (e.shape[0],):
            raise ValueError(f"quantity {name!r}: time of shape {t.shape} for {e.shape[0]} samples "
                             f"(estimate of shape {e.shape})")
        keep = np.ones(e.shape[0], dtype=bool)
        if since_s is not None:
            keep &= t >= since_s
        if until_s is not None:
            keep &= t <= until_s
        rows = np.flatnonzero(keep)
        if rows.size == 0:
            raise ValueError(f"quantity {name!r}: no sample in the window [{since_s!r}, {until_s!r}] s "
                             f"(time from {float(t[0])!r} to {float(t[-1])!r} s)")
        window_t = None if t is None else t[rows]
        if not (rows.size == e.shape[0]):
            e, r = e[rows], r[rows]
        bad_truth = ~np.isfinite(r)
        if bad_truth.any():
            where = _where(tuple(int(i) for i in np.argwhere(bad_truth)[0]), window_t)
            raise ValueError(f"quantity {name!r}: the truth is not finite ({float(r[bad_truth][0])!r}) {where}")
        bad = ~np.isfinite(e)
        if bad.any() and nan == "raise":
            where = _where(tuple(int(i) for i in np.argwhere(bad)[0]), window_t)
            raise ValueError(f"quantity {name!r}: the estimate is not finite ({float(e[bad][0])!r}) {where}; "
                             "nan='omit' leaves such values out")
        d = e - r
        if bad.any():
            d = d[~bad]
        if d.size == 0:
            out[name] = ErrorMetric(name, None, None, None, 0)
            continue
        out[name] = ErrorMetric(name, rms=float(np.sqrt(np.mean(d**2))), max_abs=float(np.abs(d).max()),
                                mean=float(np.mean(d)), n=int(d.size))
    return out


def over_seeds(metrics: Sequence[ErrorMetric]) -> dict[str, float | int]:
    """Mean and spread of one quantity's metrics over seeds (one metric per seed).

    With ``m`` metrics of RMS ``rms_i`` and largest error ``max_i``::

        rms_mean   = sum(rms_i) / m
        rms_spread = sqrt(sum((rms_i - rms_mean)**2) / (m - 1))   (sample std, ddof = 1)

    and ``max_mean``, ``max_spread`` the same of ``max_i``. One seed (``m == 1``): the
    spreads are 0.0 (nothing was seen to vary; ``n = 1`` says how much it is worth).

    Parameters
    ----------
    metrics
        :class:`ErrorMetric` of the same quantity (same name), one per seed.

    Returns
    -------
    dict
        ``{"rms_mean", "rms_spread", "max_mean", "max_spread", "n"}``, ``n = m``.

    Raises
    ------
    ValueError
        No metric; a metric without figures (``n == 0``, naming its position); metrics of
        different quantities (naming them).
    """
    metrics = list(metrics)
    if not metrics:
        raise ValueError("over_seeds needs at least one metric, got none")
    quantity = {m.name for m in metrics}
    if len(quantity) > 1:
        raise ValueError(f"over_seeds: metrics of different quantities {sorted(quantity)}; one quantity per call")
    for i, m in enumerate(metrics):
        if m.rms is None or m.max_abs is None:
            raise ValueError(f"over_seeds: metric {i} of {m.name!r} has no figures (n = {m.n})")
    rms = np.array([m.rms for m in metrics], dtype=float)
    mx = np.array([m.max_abs for m in metrics], dtype=float)
    one = len(metrics) == 1
    return {"rms_mean": float(np.mean(rms)), "rms_spread": 0.0 if one else float(np.std(rms, ddof=1)),
            "max_mean": float(np.mean(mx)), "max_spread": 0.0 if one else float(np.std(mx, ddof=1)),
            "n": len(metrics)}
