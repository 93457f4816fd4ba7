"""The kernels compiled beside the prototype (studies.kernel_warm_up)."""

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
