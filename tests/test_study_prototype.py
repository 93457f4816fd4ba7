"""The prototype study: what it writes, and what it refuses to write."""

import json
import re
import subprocess

import pytest

from studies.prototype import main
from studies.provenance import REPO_ROOT
from vehicle.maneuver import maneuver_from_dict
from vehicle.parameters import DEFAULT_PARAMETER_FILE, load_parameters
from vehicle.prototype import Prototype
from vehicle.run import SimulationError, VehicleRun


def test_short_run_writes_all_outputs(tmp_path):
    out = tmp_path / "proto"
    assert main(["--t-end", "0.05", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"inputs.png", "path.png", "speed_lateral.png", "channels.png", "trajectory.npz", "summary.json"} <= names
    summary = json.loads((out / "summary.json").read_text())
    for key in ("cpu_time_s", "steps", "newton_iterations", "dof", "final_speed_kmh",
                "peak_lateral_acceleration", "max_cone_violation_m"):
        assert key in summary
    assert summary["steps"] == 50 and summary["dof"] == 14
    assert summary["provenance"]["command"].startswith("python -m studies.prototype --t-end 0.05")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True)
    revision = summary["provenance"]["git_revision"]
    if head.returncode == 0:        # a checkout: this commit, perhaps with uncommitted changes
        assert re.fullmatch(r"[0-9a-f]{40}(-dirty)?", revision), revision
        assert revision[:40] == head.stdout.strip()
    else:
        assert revision == "unknown"
    run = VehicleRun.load_npz(out / "trajectory.npz")
    assert run.channels.shape == (51, 14)


def test_invalid_parameter_file_leaves_no_results(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_PARAMETER_FILE.read_text().replace("mass_kg = 1340.0", "mass_kg = -1340.0"))
    out = tmp_path / "proto"
    assert main(["--params", str(bad), "--out", str(out), "--t-end", "0.01"]) == 2
    assert "'chassis.mass_kg' must be > 0" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]    # no temporary folder either


def test_bad_time_step_is_named(tmp_path, capsys):
    assert main(["--dt", "-0.001", "--out", str(tmp_path / "x"), "--t-end", "0.01"]) == 2
    assert "argument --dt: must be a positive number, got '-0.001'" in capsys.readouterr().err
    assert main(["--dt", "0.02", "--out", str(tmp_path / "x"), "--t-end", "0.05"]) == 2
    assert "dt = 0.02 s must be in (0, 0.01]" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_second_run_replaces_its_own_files_and_keeps_the_users(tmp_path):
    out = tmp_path / "proto"
    assert main(["--t-end", "0.01", "--out", str(out)]) == 0
    marker = json.loads((out / ".study-output.json").read_text())
    assert marker["study"] == "studies.prototype"
    assert set(marker["files"]) == {p.name for p in out.iterdir()} - {".study-output.json"}
    (out / "notes.md").write_text("my notes")
    assert main(["--t-end", "0.02", "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["steps"] == 20
    assert (out / "notes.md").read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["proto"]


def test_diverging_run_raises_with_the_time():
    absurd = maneuver_from_dict({
        "name": "absurd", "t_end_s": 0.5,
        "rack_m": {"knots": [[0.0, 0.0]]},
        "rear_torque_N_m": {"knots": [[0.0, 0.0], [0.01, 5e7]]},
    })
    with pytest.raises(SimulationError, match=r"t = \d+\.\d+ s"):
        Prototype(load_parameters(), absurd).simulate()
