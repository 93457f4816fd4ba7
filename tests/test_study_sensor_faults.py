"""The sensor-fault study on a short horizon: an outlier rejected, a blackout bridged."""

import json

import numpy as np
import pytest

from studies.sensor_faults import CASES, FAULTS, Window, apply_fault, fault_window, main, recovery_time
from vehicle.measurements import CHANNEL_NAMES


@pytest.fixture(scope="module")
def short_study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sensor_faults")
    out = tmp / "faults"
    args = ["--t-end", "0.6", "--fault-time", "0.3", "--cases", "clean", "outlier_1m", "blackout", "--jobs", "1",
            "--out", str(out), "--cache-dir", str(tmp / "cache")]
    code = main(args)
    return code, out


def test_short_study_writes_its_outputs(short_study):
    code, out = short_study
    assert code == 0
    assert {"summary.json", "table.md", "figure.png", ".study-output.json"} == {p.name for p in out.iterdir()}
    s = json.loads((out / "summary.json").read_text())
    assert list(s["cases"]) == ["clean", "outlier_1m", "blackout"]
    assert s["parameters"]["fault_onset_s"] == pytest.approx(0.3)
    assert "--fault-time 0.3" in s["provenance"]["command"]
    table = (out / "table.md").read_text()
    for case in s["cases"]:
        assert f"| {case} |" in table
    assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_clean_run_never_trips_the_gate(short_study):
    s = json.loads((short_study[1] / "summary.json").read_text())
    clean = s["cases"]["clean"]
    assert clean["ran_to_end"] and clean["steps_done"] == 600
    assert clean["counters"]["rejected_channels"] == 0 and clean["predict_only_steps"] == 0
    assert max(clean["max_abs_standardized_innovation"].values()) < s["parameters"]["gate"]["sigmas"]
    assert clean["detected"] is None and clean["recovery_time_s"] is None


def test_outlier_is_rejected_at_once_and_leaves_no_trace(short_study):
    s = json.loads((short_study[1] / "summary.json").read_text())
    c = s["cases"]["outlier_1m"]
    assert c["ran_to_end"] and c["failure"] is None
    assert c["detected"] is True and c["first_detection_delay_s"] == 0.0
    assert c["window"]["onset_s"] == pytest.approx(0.3) and c["window"]["samples"] == 1
    # the 1 m sample is rejected, alone; p1_z stays on the truth (the clean run's error is ~0.01 mm)
    assert c["gate_rejections_of_channel"] == {"in_window": 1, "window_samples": 1, "after_window": 0,
                                               "last_s": pytest.approx(0.3)}
    assert c["counters"]["rejected_channels"] == 1
    assert c["errors"]["p1_z"]["max"] < 0.01
    assert c["errors"]["p1_z"]["max"] < 2 * c["errors"]["p1_z"]["clean"]["max"]
    assert c["recovery_time_s"] == 0.0


def test_blackout_steps_are_predict_only_and_the_observer_recovers(short_study):
    s = json.loads((short_study[1] / "summary.json").read_text())
    c = s["cases"]["blackout"]
    assert c["ran_to_end"] and c["detected"] is True
    assert c["window"]["samples"] == 100 and c["predict_only_steps"] == 100
    assert c["counters"]["predict_only_steps"] == 100
    assert c["recovery_time_s"] is not None and c["recovery_time_s"] < 0.2
    assert c["errors"]["p1_z"]["max"] < 0.01


def test_bad_fault_time_is_refused_naming_the_option(tmp_path, capsys):
    out = tmp_path / "faults"
    assert main(["--fault-time", "-1", "--out", str(out), "--cache-dir", str(tmp_path / "c")]) == 2
    assert "--fault-time" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "c").exists()


def test_fault_that_outlasts_the_run_is_refused(tmp_path, capsys):
    out = tmp_path / "faults"
    args = ["--t-end", "0.6", "--fault-time", "0.3", "--cases", "bias_5cm", "--out", str(out),
            "--cache-dir", str(tmp_path / "c")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--fault-time = 0.3 s: the bias_5cm fault (2 s) must end before --t-end = 0.6 s" in err
    assert not out.exists() and not (tmp_path / "c").exists()


def test_faults_change_only_their_channel_and_window():
    n, dt, onset = 50, 1e-3, 10
    measured = np.arange(n * 14, dtype=float).reshape(n, 14)
    rng = np.random.default_rng(0)
    for name in CASES:
        f = FAULTS[name]
        w = fault_window(f, onset, n, dt)
        samples, present = apply_fault(f, measured, w, dt, rng)
        changed = ~np.isclose(samples, measured, equal_nan=False)
        if f.kind in ("none", "wrong_start", "blackout"):
            assert not changed.any()
        if f.kind == "blackout":
            assert not present[w.start:w.end].any() and present[:w.start].all() and present[w.end:].all()
        if f.channel is not None:
            k = CHANNEL_NAMES.index(f.channel)
            others = np.delete(changed, k, axis=1)
            assert not others.any() and not changed[:w.start].any() and not changed[w.end:].any()
    drift = apply_fault(FAULTS["drift"], measured, Window(onset, onset + 5), dt, rng)[0]
    np.testing.assert_allclose(drift[onset:onset + 5, 2] - measured[onset:onset + 5, 2], 0.01 * dt * np.arange(5))
    stuck = apply_fault(FAULTS["stuck"], measured, Window(onset, onset + 5), dt, rng)[0]
    k = CHANNEL_NAMES.index("d_fl")
    assert np.all(stuck[onset:onset + 5, k] == measured[onset, k]) and stuck[onset + 5, k] == measured[onset + 5, k]
    # the dropouts come from the generator given: same seed, same mask
    a = apply_fault(FAULTS["dropouts"], measured, fault_window(FAULTS["dropouts"], 0, n, dt), dt,
                    np.random.default_rng(3))[0]
    b = apply_fault(FAULTS["dropouts"], measured, fault_window(FAULTS["dropouts"], 0, n, dt), dt,
                    np.random.default_rng(3))[0]
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    assert 0.05 < np.isnan(a).mean() < 0.15


def test_recovery_time_is_when_the_error_stays_within_the_bound():
    t = np.arange(10) * 0.1
    bound = np.ones(10)
    assert recovery_time(t, np.zeros(10), bound, 2) == 0.0
    err = np.array([0, 0, 5, 5, 0.5, 3, 0.5, 0.5, 0.5, 0.5])
    assert recovery_time(t, err, bound, 2) == pytest.approx(0.4)      # stays within from t = 0.6
    assert recovery_time(t, np.r_[np.zeros(9), 2.0], bound, 2) is None
    assert recovery_time(t, np.zeros(10), np.r_[np.ones(9), np.nan], 2) is None


def test_a_failing_update_is_recorded_and_the_study_still_reports(tmp_path, monkeypatch, capsys):
    from observer.filters.ekf import EKFObserver
    from observer.integrator import NewtonError

    original = EKFObserver.update

    def failing(self, t, y):
        if t > 0.0305:
            raise NewtonError(f"injected failure at t = {t:.4f} s")
        return original(self, t, y)

    monkeypatch.setattr(EKFObserver, "update", failing)
    out = tmp_path / "faults"
    args = ["--t-end", "0.05", "--fault-time", "0.02", "--cases", "outlier_1m", "--jobs", "1", "--out", str(out),
            "--cache-dir", str(tmp_path / "cache")]
    assert main(args) == 0
    s = json.loads((out / "summary.json").read_text())       # no NaN reached it (write_json refuses NaN)
    for case in ("clean", "outlier_1m"):
        c = s["cases"][case]
        assert not c["ran_to_end"] and c["steps_done"] == 30
        assert c["failure"]["time_s"] == pytest.approx(0.031) and c["failure"]["type"] == "NewtonError"
        assert "injected failure" in c["failure"]["message"]
        assert c["recovery_time_s"] is None and c["rejected_at_end"] is None
    assert s["cases"]["outlier_1m"]["detected"] is True
    assert "**no** (t = 0.031 s)" in (out / "table.md").read_text()
    assert "the run ended at t = 0.0310 s: NewtonError: injected failure" in capsys.readouterr().out
