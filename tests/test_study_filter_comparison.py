"""The EKF/UKF comparison study on tiny windows (about 10 s)."""

import json

from studies.filter_comparison import main


def test_short_study_writes_its_outputs_and_the_ukf_tracks(tmp_path):
    out = tmp_path / "fc"
    args = ["--t-end", "0.01", "--four-bar-t-end", "0.2", "--seed", "5", "--out", str(out),
            "--cache-dir", str(tmp_path / "cache")]
    assert main(args) == 0
    assert {"summary.json", "table.md", "figure.png", ".study-output.json"} == {p.name for p in out.iterdir()}
    s = json.loads((out / "summary.json").read_text())
    assert {"provenance", "parameters", "four_bar", "car", "cost_ratio_ukf_to_ekf"} <= set(s)
    assert s["parameters"]["seed"] == 5 and "--seed 5" in s["provenance"]["command"]
    fb = s["four_bar"]
    for case in ("noise_free", "noisy"):
        for name in ("ekf", "ukf"):
            m = fb["cases"][case][name]
            assert {"rms_z", "rms_z_second_half", "rms_w", "cpu_per_step_s", "steps"} <= set(m)
            assert m["steps"] == 200 and m["cpu_per_step_s"] > 0
    # from 0.15 rad off, the UKF is on the truth within 1 mrad over the second 0.1 s ...
    assert fb["cases"]["noise_free"]["ukf"]["rms_z_second_half"] < 1e-3
    # ... and with noisy sensors it filters: well under the sensor's standard deviation
    assert fb["cases"]["noisy"]["ukf"]["rms_z_second_half"] < fb["sensor_std_rad"] / 3
    car = s["car"]
    assert car["t_end_s"] == 0.01 and not car["prototype_cached"]
    for name in ("ekf", "ukf"):
        assert car[name]["steps"] == 10
        assert len(car[name]["rms_per_channel"]) == len(car[name]["rms_per_channel_second_half"]) == 14
    assert car["ukf"]["rms_per_channel"]["p1_z"] < 1e-3        # within 1 mm of the prototype
    # the UKF integrates 2 (2 n_i) + 1 sigma points per step: it costs more
    assert s["cost_ratio_ukf_to_ekf"]["four_bar"] > 1 and s["cost_ratio_ukf_to_ekf"]["car"] > 1
    assert "| car, noise-free (p1_z) | ukf |" in (out / "table.md").read_text()


def test_bad_window_is_refused_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "fc"
    assert main(["--t-end", "0.0005", "--out", str(out), "--cache-dir", str(tmp_path / "c")]) == 2
    assert "--t-end = 0.0005 s must cover at least two steps" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "c").exists()
