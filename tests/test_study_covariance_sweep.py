"""The measurement-covariance sweep on a short horizon."""

import json

from studies.covariance_sweep import main


def test_larger_xi_trusts_the_model_more(tmp_path):
    out = tmp_path / "sweep"
    args = ["--t-end", "0.1", "--scales", "1", "10000", "--out", str(out), "--cache-dir", str(tmp_path / "c")]
    assert main(args) == 0
    assert {"sweep.png", "table.md", "summary.json"} <= {p.name for p in out.iterdir()}
    rows = json.loads((out / "summary.json").read_text())["rows"]
    # the model's bias (the 100 kg gap) grows with Xi; the sensor noise in the estimate shrinks
    assert rows[1]["gap_com_z"] > 3 * rows[0]["gap_com_z"]
    assert rows[1]["noisy_com_z"] - rows[1]["gap_com_z"] < rows[0]["noisy_com_z"] - rows[0]["gap_com_z"]


def test_bad_scale_is_refused(tmp_path, capsys):
    assert main(["--scales", "-1", "--out", str(tmp_path / "x"), "--t-end", "0.01"]) == 2
    assert "argument --scales: must be a positive number, got '-1'" in capsys.readouterr().err
    assert main(["--scales", "1", "nan", "--out", str(tmp_path / "x"), "--t-end", "0.01"]) == 2
    assert "argument --scales: must be a finite number, got 'nan'" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
