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


#: run in a fresh process (in this one, other tests have loaded the kernels already): the
#: compiled overloads the Python entries of an update's rare paths add after the paper's
#: observer is built, by kernel
_RARE_PATHS = """
import json, sys
from numba.core.registry import CPUDispatcher
from observer.car.inputs import maneuver_inputs
from observer.car.simulate import car_observer
from observer.integrator import TrapezoidalIntegrator
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters

def overloads():
    return {f"{name}.{attr}": len(value.overloads) for name, module in list(sys.modules.items())
            if name.startswith("observer.") for attr, value in vars(module).items() if isinstance(value, CPUDispatcher)}

maneuver = load_maneuver()
car, obs = car_observer(load_parameters(variant="model"), maneuver, dt=1e-3)
before = overloads()
k = obs.kinematics
k.with_velocity(obs.state, obs.w + 0.01)          # the trial state of a step retried with a fresh tangent
car.inputs.set(maneuver_inputs(maneuver, obs.t + obs.dt))     # as the update sets them, then
integ = TrapezoidalIntegrator(k, obs.z, obs.w, obs.dt / 2, t0=obs.t)     # the substepped prediction
integ.restart(obs.t, obs.state, obs.w)
integ.step()
obs.update(obs.t + obs.dt, None)                  # a predict-only update and its deferred work
obs.run_deferred()
after = overloads()
print(json.dumps({name: after[name] - before.get(name, 0) for name in after if after[name] != before.get(name, 0)}))
"""


def test_no_kernel_is_loaded_on_an_updates_rare_paths_after_the_observer_is_built():
    """A kernel first called inside an update is loaded from numba's cache there (10-25 ms),
    or compiled (seconds): the noisy paper run's one substepped prediction took 13-30 ms
    for that, the retry's ``with_velocity`` loading ``acceleration_offset``."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.run([sys.executable, "-c", _RARE_PATHS], cwd=Path(__file__).resolve().parents[1],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == {}
