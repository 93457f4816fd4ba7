"""The paper's study on a short horizon: outputs, cache, and the observer beating the model."""

import json

import pytest

from studies.passat_observer import main
from studies.prototype_cache import CacheWarning


def test_short_study_writes_figure4_table1_and_errors(tmp_path):
    out, cache = tmp_path / "po", tmp_path / "cache"
    args = ["--t-end", "0.1", "--out", str(out), "--cache-dir", str(cache)]
    assert main(args) == 0
    assert {"figure3.png", "figure4.png", "table1.md", "summary.json"} <= {p.name for p in out.iterdir()}
    s = json.loads((out / "summary.json").read_text())
    for run in ("prototype", "model", "observer"):
        assert {"cpu_time_s", "newton_iterations", "steps"} <= set(s["runs"][run])
        assert s["runs"][run]["steps"] == 100
    for who in ("model", "observer"):
        for key in ("com_x", "com_y", "com_z", "roll", "pitch", "yaw"):
            assert {"rms", "max"} == set(s["errors"][who][key])
    # the extra 100 kg sits the model lower; the observer pulls it back to the sensors
    assert s["errors"]["observer"]["com_z"]["rms"] < 0.5 * s["errors"]["model"]["com_z"]["rms"]
    assert not s["prototype_cached"]
    # a second run with the same inputs reuses the prototype and says so
    assert main(args) == 0
    s2 = json.loads((out / "summary.json").read_text())
    assert s2["prototype_cached"]
    assert "cached run" in (out / "table1.md").read_text()


def test_no_cache_runs_the_prototype_anew_and_repairs_the_entry(tmp_path, recwarn):
    out, cache = tmp_path / "po", tmp_path / "cache"
    args = ["--t-end", "0.02", "--out", str(out), "--cache-dir", str(cache)]
    assert main(args) == 0
    (npz,) = cache.glob("prototype-*.npz")
    npz.write_bytes(npz.read_bytes()[:100])          # truncated: every later run would warn
    assert main(args + ["--no-cache"]) == 0
    assert not json.loads((out / "summary.json").read_text())["prototype_cached"]
    assert not [w for w in recwarn if issubclass(w.category, CacheWarning)]
    assert main(args) == 0                           # the refreshed entry is whole and reused
    assert json.loads((out / "summary.json").read_text())["prototype_cached"]
    assert not [w for w in recwarn if issubclass(w.category, CacheWarning)]


@pytest.mark.slow
def test_full_study_observer_tracks_the_prototype(tmp_path):
    """The README's main command on its defaults (22.9 s at 1 ms, fresh prototype run):
    the paper's result, the observer far closer to the prototype than the model."""
    out = tmp_path / "po"
    assert main(["--out", str(out), "--cache-dir", str(tmp_path / "cache")]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert {r: s["runs"][r]["steps"] for r in ("prototype", "model", "observer")} == {
        "prototype": 22900, "model": 22900, "observer": 22900}
    model, observer = s["errors"]["model"], s["errors"]["observer"]
    # the extra 100 kg: the model sits lower and pitches; the observer removes most of it
    assert model["com_z"]["rms"] > 5e-3
    assert observer["com_z"]["rms"] < 0.05 * model["com_z"]["rms"]
    assert observer["pitch"]["rms"] < 0.05 * model["pitch"]["rms"]
    # the model drifts along the course (heavier car, same torque); the observer does not
    assert model["com_x"]["rms"] > 1.0 and observer["com_x"]["rms"] < 1e-2
    for name, e in observer["channels"].items():
        assert e["rms"] < model["channels"][name]["rms"], name
    assert s["runs"]["observer"]["iterations_per_step"] < 3.0
