"""Exit codes and messages of the studies: 2 on bad input naming the option, 130 on Ctrl-C."""

import argparse
import importlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from studies.cli import nonnegative_int, positive_float, positive_int, run_main
from studies.provenance import REPO_ROOT
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters
from vehicle.prototype import Prototype


# ------------------------------------------------------------------------ validators
@pytest.mark.parametrize("text", ["0", "-1", "-0.0", "nan", "NaN", "inf", "-inf", "abc", ""])
def test_positive_float_refuses(text):
    with pytest.raises(argparse.ArgumentTypeError, match=repr(text)):
        positive_float(text)


def test_validators_accept_good_values():
    assert positive_float("1e-3") == 1e-3
    assert positive_int("3") == 3 and nonnegative_int("0") == 0
    for bad, check in (("0", positive_int), ("1.5", positive_int), ("-1", nonnegative_int)):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            check(bad)


# ---------------------------------------------------------- bad options, every study
BAD_OPTIONS = [
    ("prototype", ["--dt", "0"], "--dt"),
    ("prototype", ["--dt", "-1"], "--dt"),
    ("prototype", ["--t-end", "-1"], "--t-end"),
    ("prototype", ["--t-end", "nan"], "--t-end"),
    ("passat_observer", ["--xi-scale", "0"], "--xi-scale"),
    ("passat_observer", ["--dt", "nan"], "--dt"),
    ("passat_observer", ["--t-end", "inf"], "--t-end"),
    ("benchmark", ["--repeats", "0"], "--repeats"),
    ("benchmark", ["--observer-t-end", "-5"], "--observer-t-end"),
    ("covariance_sweep", ["--scales", "1", "0"], "--scales"),
    ("covariance_sweep", ["--seed", "-1"], "--seed"),
    ("filter_comparison", ["--alpha", "0"], "--alpha"),
    ("filter_comparison", ["--four-bar-t-end", "nan"], "--four-bar-t-end"),
    ("cross_check", ["--dts", "0.001", "0"], "--dts"),
    ("tune_maneuver", ["--knot-spacing", "0"], "--knot-spacing"),
    ("tune_maneuver", ["--gain", "nan"], "--gain"),
]


@pytest.mark.parametrize("study, args, option", BAD_OPTIONS)
def test_bad_option_exits_2_naming_it_and_writes_nothing(study, args, option, tmp_path, capsys):
    main = importlib.import_module(f"studies.{study}").main
    out_args = [] if study == "tune_maneuver" else ["--out", str(tmp_path / "out")]
    assert main(args + out_args) == 2
    err = capsys.readouterr().err
    assert f"argument {option}: " in err and repr(args[-1]) in err
    assert list(tmp_path.iterdir()) == []


def test_bad_option_exits_2_from_the_command_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "studies.prototype", "--dt", "0", "--out", str(tmp_path / "o")],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "argument --dt: must be a positive number, got '0'" in proc.stderr
    assert "Traceback" not in proc.stderr


# ------------------------------------------------------------------------------ Ctrl-C
def test_run_main_turns_ctrl_c_into_130(capsys):
    def run_study(args, argv):
        raise KeyboardInterrupt

    def report(summary, args):
        raise AssertionError("no report after an interrupt")

    assert run_main("studies.x", [], lambda argv: argparse.Namespace(), run_study, report) == 130
    assert capsys.readouterr().err == "studies.x: interrupted\n"


def test_ctrl_c_during_the_exudyn_solve_raises_keyboard_interrupt_after_the_step():
    """In the process: SIGINT 1.5 s into a 20 s run stops Exudyn at the next step, and the
    interrupt comes out of simulate() as KeyboardInterrupt, not as a solver error."""
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("SIGINT has a handler of its own here")
    proto = Prototype(load_parameters(), load_maneuver())
    proto.solve_static()
    timer = threading.Timer(1.5, os.kill, (os.getpid(), signal.SIGINT))
    start = time.perf_counter()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            proto.simulate(20.0, static_start=False)
    finally:
        timer.cancel()
    assert time.perf_counter() - start < 10.0
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored
    assert 0.0 < proto.mbs.systemData.GetTime() < 20.0


def _wait_until_imported(pid: int, timeout_s: float) -> None:
    """Until the study's process has loaded Exudyn and matplotlib (its last imports)."""
    maps = Path(f"/proc/{pid}/maps")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            text = maps.read_text()
        except OSError:
            return
        if "exudyn" in text and "matplotlib" in text:
            return
        time.sleep(0.1)


def test_ctrl_c_exits_130_with_a_plain_message(tmp_path):
    """``python -m studies.prototype`` on 30 s of maneuver (about 40 s), SIGINT once it runs."""
    out = tmp_path / "proto"
    proc = subprocess.Popen([sys.executable, "-m", "studies.prototype", "--t-end", "30", "--out", str(out)],
                            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        _wait_until_imported(proc.pid, timeout_s=30.0)
        time.sleep(2.0)             # into the build, the static solve or the dynamic solve
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "studies.prototype: interrupted"
    assert "Traceback" not in stderr and "USER FUNCTION" not in stderr and "FAILED" not in stdout
    assert not out.exists()


def test_ctrl_c_while_importing_exits_130_with_a_plain_message():
    """SIGINT before the study's imports are done (numpy, Exudyn, matplotlib): no traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "studies.prototype", "--t-end", "0.01", "--out", "/nonexistent/x"],
                            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    maps = Path(f"/proc/{proc.pid}/maps")
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:      # numpy is in, matplotlib not yet
        try:
            text = maps.read_text()
        except OSError:
            break
        if "numpy" in text:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "studies.prototype: interrupted"
    assert "Traceback" not in stderr
