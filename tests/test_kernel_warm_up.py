"""The kernels compiled beside the prototype (studies.kernel_warm_up)."""

import subprocess
import sys
from pathlib import Path

import pytest

from studies.kernel_warm_up import MIN_SIMULATED_S, KernelWarmUp, start_up_run


def test_a_short_prototype_run_starts_no_process():
    warm_up = KernelWarmUp(None, None, 1e-3, 0.5 * MIN_SIMULATED_S)
    warm_up.start()
    assert not warm_up.started and warm_up.wait() is None


def test_a_failed_warm_up_is_reported_and_leaves_the_compilation_to_the_study(tmp_path):
    bad = tmp_path / "params.toml"
    bad.write_text("this is not a parameter file [")
    warm_up = KernelWarmUp(bad, None, 1e-3, 10.0)
    warm_up.start()
    warm_up.start()                      # once only
    assert warm_up.started
    message = warm_up.wait()
    assert "failed (exit code 1)" in message and "compile now" in message


def test_what_the_process_runs_builds_and_steps_the_model_and_the_observer():
    start_up_run(None, None, 1e-3)      # raises if any part fails


@pytest.mark.slow
def test_the_process_compiles_with_the_default_files():
    warm_up = KernelWarmUp(None, None, 1e-3, 22.9)
    warm_up.start()
    assert warm_up.wait().startswith("kernels: compiled (or loaded from the cache) beside the prototype")


_SPECIALIZATIONS = """
import numpy as np
from observer.car.simulate import car_observer
from observer.filters.filter_kernels import compile_filter_kernels
from observer.filters.gated_measurement_kernel import gated_measurement
from observer.filters.van_loan_kernel import lyapunov_transition
from observer.natural.compiled.dense_kernels import is_positive_definite
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters

kernels = (gated_measurement, lyapunov_transition, is_positive_definite)
compile_filter_kernels()
ahead = [list(k.signatures) for k in kernels]
_, obs = car_observer(load_parameters(variant="model"), load_maneuver(), 1e-3, refresh_every=2, refresh_spread=2)
y = obs.state.q[obs.kinematics.iz]
for k in range(1, 6):
    obs.update(k * 1e-3, y)
    obs.run_deferred()
obs.update(6e-3, np.full(y.size, np.nan))      # every channel missing: the general path
after = [list(k.signatures) for k in kernels]
print(ahead == after, [len(a) for a in ahead])
"""


def test_the_filter_process_compiles_the_specializations_the_observer_calls():
    """In a fresh process, :func:`compile_filter_kernels` and then the car's observer (its
    set-up, updates, refreshes and one update on the general path): the observer asks for no
    specialization beyond the one of each kernel compiled ahead."""
    out = subprocess.run([sys.executable, "-c", _SPECIALIZATIONS], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.split() == ["True", "[1,", "1,", "1]"]
