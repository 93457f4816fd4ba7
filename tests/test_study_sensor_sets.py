"""The sensor-set study on a tiny run: its summary, its folder rules, its repeatability, its CLI."""

import json
import math
from concurrent.futures import ThreadPoolExecutor

import pytest

from studies.sensor_sets import main, parse_args, run_study
from studies.sensor_sets_runs import seed_sequence

T_END = "1.0"


def _numbers(tree, path=""):
    """Every number of a JSON tree with its path."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        yield path, tree


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sensor_sets")
    out, cache = tmp / "sets", tmp / "cache"
    code = main(["--t-end", T_END, "--seeds", "1", "--sets", "esc", "paper", "--maneuvers", "iso3888",
                 "--workers", "1", "--out", str(out), "--cache-dir", str(cache)])
    return code, out, cache, tmp


def test_tiny_run_writes_its_outputs_and_summary_keys(tiny):
    code, out, _, _ = tiny
    assert code == 0
    assert {p.name for p in out.iterdir()} == {"summary.json", "table.md", "traces_iso3888.png",
                                               "errors_iso3888.png", ".study-output.json"}
    s = json.loads((out / "summary.json").read_text())
    assert s["sets_maneuver"] == "iso3888" and list(s["sets"]) == ["esc", "paper"]
    assert s["sets"] == s["maneuvers"]["iso3888"]["sets"]
    esc, paper = s["sets"]["esc"], s["sets"]["paper"]
    assert "single_track" in esc and "single_track" not in paper
    for q in ("sideslip_deg", "speed_m_s", "roll_deg", "yaw_rate_deg_s"):
        assert set(esc["multibody"][q]) >= {"rms_mean", "rms_spread", "max_mean"}
    for q in ("wheel_load_N", "wheel_load_pct_static", "lateral_force_N"):
        assert set(esc["multibody"][q]) >= {"fl", "fr", "rl", "rr"}
        assert esc["multibody"][q]["fl"]["rms_spread"] == 0.0          # one seed
    assert set(esc["single_track"]["lateral_force_N"]) == {"front_axle", "rear_axle"}
    assert esc["single_track"]["roll_deg"] == {"estimated": False}
    assert esc["single_track"]["wheel_load_N"] == {"estimated": False}
    # without GNSS the position and heading are not observable: not reported as errors
    for k in ("com_x", "com_y", "yaw"):
        assert esc["multibody"]["fig4"][k]["observable"] is False
        assert "rms_mean" in paper["multibody"]["fig4"][k]
    assert "rms_mean" in esc["multibody"]["fig4"]["com_z"]
    a = s["aims"]
    assert a["evaluated"] is True and a["conditions_met"] is False          # a shortened run
    for k in ("sideslip_rms_deg", "speed_rms_m_s", "roll_rms_deg", "wheel_load_rms_pct_static",
              "sideslip_single_track_over_multibody"):
        assert isinstance(a[k]["reached"], bool) and math.isfinite(a[k]["value"])
    run = s["maneuvers"]["iso3888"]["runs"]["esc"][0]
    for k in ("cpu_time_s", "newton_iterations_per_step", "mean_nis_per_dof", "rejected_samples", "counters"):
        assert k in run
    assert f"--t-end {T_END}" in s["provenance"]["command"] and s["provenance"]["git_revision"]
    assert s["maneuvers"]["iso3888"]["t_end_s"] == pytest.approx(float(T_END))
    for path, value in _numbers(s):
        assert math.isfinite(value), path
    assert "| sideslip (deg) |" in (out / "table.md").read_text()
    assert (out / "traces_iso3888.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_same_numbers_on_another_executor(tiny):
    _, out, cache, tmp = tiny
    first = json.loads((out / "summary.json").read_text())["sets"]["esc"]
    argv = ["--t-end", T_END, "--seeds", "1", "--sets", "esc", "--maneuvers", "iso3888",
            "--out", str(tmp / "again"), "--cache-dir", str(cache)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        again = run_study(parse_args(argv), argv, executor=pool)["sets"]["esc"]
    for est in ("multibody", "single_track"):
        assert again[est] == first[est]


def test_seed_streams_differ_by_maneuver_and_seed():
    a, b, c = (seed_sequence(m, s).generate_state(2).tolist() for m, s in (("iso3888", 0), ("iso3888", 1),
                                                                          ("sine_steer", 0)))
    assert a != b and a != c and a == seed_sequence("iso3888", 0).generate_state(2).tolist()


def test_foreign_folder_is_refused_and_left_alone(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    assert main(["--t-end", T_END, "--seeds", "1", "--out", str(out), "--cache-dir", str(tmp_path / "c")]) == 2
    assert "--out" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["notes.txt"] and not (tmp_path / "c").exists()


@pytest.mark.parametrize("args, option", [
    (["--seeds", "0"], "--seeds"), (["--workers", "0"], "--workers"), (["--t-end", "-1"], "--t-end"),
    (["--t-end", "nan"], "--t-end"), (["--sets", "lidar"], "--sets"), (["--maneuvers", "slalom"], "--maneuvers"),
    (["--t-end", "99"], "--t-end"),
])
def test_bad_values_exit_2_naming_the_option(tmp_path, capsys, args, option):
    out = tmp_path / "o"
    assert main([*args, "--out", str(out), "--cache-dir", str(tmp_path / "c")]) == 2
    assert option in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "c").exists()
