"""The paper's study on a short horizon: outputs, cache, and the observer beating the model."""

import json

from studies.passat_observer import main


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
