"""observer.metrics: known answers, windows, NaN and shape errors, the spread over seeds."""

import numpy as np
import pytest

from observer.metrics import ErrorMetric, error_metrics, over_seeds


def test_constant_offset():
    truth = np.linspace(0.0, 1.0, 11)
    m = error_metrics(truth + 0.25, truth)["value"]
    assert (m.rms, m.max_abs, m.mean, m.n) == pytest.approx((0.25, 0.25, 0.25, 11))
    assert m.as_dict() == {"rms": m.rms, "max_abs": m.max_abs, "mean": m.mean, "n": 11}


def test_sine_against_zero():
    t = np.linspace(0.0, 1.0, 1000, endpoint=False)          # whole periods
    m = error_metrics({"s": 2.0 * np.sin(2 * np.pi * 3 * t)}, {"s": np.zeros_like(t)}, t)["s"]
    assert m.rms == pytest.approx(2.0 / np.sqrt(2.0), rel=1e-12)
    assert m.mean == pytest.approx(0.0, abs=1e-12)
    assert m.max_abs == pytest.approx(2.0, rel=1e-4)


def test_max_abs_is_unsigned_and_mean_signed():
    m = error_metrics(np.array([0.0, -3.0, 1.0]), np.zeros(3), names="x")["x"]
    assert m.max_abs == 3.0
    assert m.mean == pytest.approx(-2.0 / 3.0)


def test_columns_pooled_or_split_by_names():
    est = np.column_stack([np.full(4, 1.0), np.full(4, 3.0)])
    pooled = error_metrics(est, np.zeros((4, 2)))["value"]
    assert pooled.rms == pytest.approx(np.sqrt(5.0)) and pooled.n == 8
    split = error_metrics(est, np.zeros((4, 2)), names=["a", "b"])
    assert list(split) == ["a", "b"]
    assert (split["a"].rms, split["b"].max_abs, split["b"].n) == (1.0, 3.0, 4)


def test_window_keeps_both_ends():
    t = np.arange(10) * 0.1
    est = np.arange(10.0)
    m = error_metrics(est, np.zeros(10), t, since_s=t[5], names="x")["x"]     # the second half
    assert m.n == 5 and m.max_abs == 9.0 and m.rms == pytest.approx(np.sqrt(np.mean(est[5:] ** 2)))
    m = error_metrics(est, np.zeros(10), t, since_s=t[2], until_s=t[4], names="x")["x"]
    assert (m.n, m.mean) == (3, pytest.approx(3.0))


def test_window_errors():
    t = np.arange(5) * 0.1
    with pytest.raises(ValueError, match="needs the sample times"):
        error_metrics(np.zeros(5), np.zeros(5), since_s=0.1)
    with pytest.raises(ValueError, match="no sample in the window"):
        error_metrics(np.zeros(5), np.zeros(5), t, since_s=1.0)
    with pytest.raises(ValueError, match="is after until_s"):
        error_metrics(np.zeros(5), np.zeros(5), t, since_s=0.3, until_s=0.1)
    with pytest.raises(ValueError, match=r"quantity 'x': time of shape \(4,\) for 5 samples"):
        error_metrics(np.zeros(5), np.zeros(5), t[:4], names="x")


def test_nan_raises_with_name_and_time():
    t = np.arange(6) * 0.5
    est = np.zeros((6, 2))
    est[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"quantity 'b': the estimate is not finite \(nan\) at t = 1.5 s "
                                         r"\(sample 3\)"):
        error_metrics(est, np.zeros((6, 2)), t, names=["a", "b"])
    with pytest.raises(ValueError, match=r"quantity 'value': .* at t = 1.5 s \(sample 3, column 1\)"):
        error_metrics(est, np.zeros((6, 2)), t)
    with pytest.raises(ValueError, match=r"the estimate is not finite \(inf\) at sample 2"):
        error_metrics({"q": [0.0, 0.0, np.inf]}, {"q": [0.0, 0.0, 0.0]})


def test_nan_outside_the_window_is_not_looked_at():
    t = np.arange(4.0)
    m = error_metrics(np.array([np.nan, 1.0, 1.0, 1.0]), np.zeros(4), t, since_s=1.0)["value"]
    assert (m.rms, m.n) == (1.0, 3)


def test_nan_omitted_when_told():
    est = np.array([1.0, np.nan, -2.0, np.nan])
    m = error_metrics(est, np.zeros(4), names="x", nan="omit")["x"]
    assert (m.n, m.max_abs, m.mean) == (2, 2.0, -0.5)
    assert m.rms == pytest.approx(np.sqrt(2.5))
    none = error_metrics(np.full(3, np.nan), np.zeros(3), names="x", nan="omit")["x"]
    assert none == ErrorMetric("x", None, None, None, 0)


def test_nan_in_truth_always_raises():
    with pytest.raises(ValueError, match=r"quantity 'x': the truth is not finite \(nan\) at t = 2.0 s"):
        error_metrics(np.zeros(3), np.array([0.0, 0.0, np.nan]), np.arange(3.0), names="x", nan="omit")


def test_unknown_nan_policy():
    with pytest.raises(ValueError, match="nan = 'ignore'"):
        error_metrics(np.zeros(3), np.zeros(3), nan="ignore")


def test_shape_errors_name_both_shapes():
    with pytest.raises(ValueError, match=r"quantity 'p': estimate of shape \(5,\), truth of shape \(4,\)"):
        error_metrics({"p": np.zeros(5)}, {"p": np.zeros(4)})
    with pytest.raises(ValueError, match=r"quantity 'value': estimate of shape \(5, 2\), truth of shape \(5, 3\)"):
        error_metrics(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"3 names .* for an estimate of shape \(5, 2\)"):
        error_metrics(np.zeros((5, 2)), np.zeros((5, 2)), names=["a", "b", "c"])
    with pytest.raises(ValueError, match=r"shape \(2, 2, 2\), expected \(N,\) or \(N, k\)"):
        error_metrics(np.zeros((2, 2, 2)), np.zeros((2, 2, 2)))


def test_mapping_keys():
    est, truth = {"a": [1.0], "b": [2.0]}, {"b": [0.0], "a": [0.0], "c": [5.0]}
    out = error_metrics(est, truth)
    assert list(out) == ["a", "b"]                      # the estimate's keys, in its order
    assert list(error_metrics(est, truth, names=["b"])) == ["b"]
    with pytest.raises(KeyError, match="'c' is not in the estimate"):
        error_metrics(est, truth, names="c")
    with pytest.raises(KeyError, match="'b' of the estimate is not in the truth"):
        error_metrics(est, {"a": [0.0]})
    with pytest.raises(TypeError, match="both be mappings or both arrays"):
        error_metrics(est, np.zeros(1))


def _metric(rms: float, mx: float) -> ErrorMetric:
    return ErrorMetric("x", rms, mx, 0.0, 10)


def test_over_seeds_against_numpy():
    rms, mx = np.array([1.0, 2.0, 4.0]), np.array([3.0, 5.0, 4.5])
    out = over_seeds([_metric(r, m) for r, m in zip(rms, mx)])
    assert out["n"] == 3
    assert out["rms_mean"] == pytest.approx(np.mean(rms))
    assert out["rms_spread"] == pytest.approx(np.std(rms, ddof=1))
    assert out["max_mean"] == pytest.approx(np.mean(mx))
    assert out["max_spread"] == pytest.approx(np.std(mx, ddof=1))


def test_over_seeds_one_seed():
    assert over_seeds([_metric(1.5, 2.5)]) == {"rms_mean": 1.5, "rms_spread": 0.0, "max_mean": 2.5,
                                               "max_spread": 0.0, "n": 1}


def test_over_seeds_refuses():
    with pytest.raises(ValueError, match="at least one metric"):
        over_seeds([])
    with pytest.raises(ValueError, match=r"metric 1 of 'x' has no figures \(n = 0\)"):
        over_seeds([_metric(1.0, 1.0), ErrorMetric("x", None, None, None, 0)])
    with pytest.raises(ValueError, match="different quantities"):
        over_seeds([_metric(1.0, 1.0), ErrorMetric("y", 1.0, 1.0, 0.0, 3)])
