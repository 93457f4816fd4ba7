"""The car's kernels compiled in a second process while the Exudyn prototype runs.

With an empty numba cache (a fresh machine, or after a change of a kernel's source) the
model's and the observer's kernels take longer to compile than the prototype takes to run,
and both take one core. :class:`KernelWarmUp` starts a process that does what the start-up
measurement of :mod:`studies.benchmark` does (build the car, its static equilibrium, a few
model steps, the paper's observer and a few updates): every kernel the model and the
paper's observer use is compiled into numba's disk cache (:mod:`observer.kernel_cache`)
meanwhile, and the study's own runs then load them from there. A study calls
:meth:`KernelWarmUp.start` when the prototype is about to run (not when its run comes from
the prototype cache: the kernels would then be compiled by two processes at once) and
:meth:`KernelWarmUp.wait` before its first compiled run. A prototype run of less than
:data:`MIN_SIMULATED_S` hides too little to be worth a second process (which needs about
4 s to load the kernels from a warm cache): then nothing is started.

If the process fails, the study's own runs compile the kernels (as without it) and raise
any error themselves; :meth:`~KernelWarmUp.wait` says so.
"""

from __future__ import annotations

import multiprocessing
import time
from pathlib import Path

#: model steps and observer updates of :func:`start_up_run`
WARM_UP_STEPS = 20
#: the shortest prototype run (simulated time, s) beside which the warm-up is started
MIN_SIMULATED_S = 2.0


def start_up_run(params_file: str | None, maneuver_file: str | None, dt: float, compiled: bool = True) -> None:
    """Build the car and the paper's observer from these files and run ``WARM_UP_STEPS`` of each
    (on the compiled path, which compiles or loads every kernel they use, or on the reference).

    What the warm-up process runs, and what :mod:`studies.benchmark` times as the start-up.
    """
    import numpy as np

    from observer.car.inputs import maneuver_inputs
    from observer.car.model import build_car
    from observer.car.simulate import car_observer, model_static_state
    from observer.integrator import TrapezoidalIntegrator
    from vehicle.maneuver import load_maneuver
    from vehicle.parameters import load_parameters

    params, maneuver = load_parameters(params_file), load_maneuver(maneuver_file)
    car = build_car(params, compiled=compiled)
    car.inputs.set(maneuver_inputs(maneuver, 0.0))
    z = model_static_state(car)
    integ = TrapezoidalIntegrator(car.kinematics, z, np.zeros(z.size), dt)
    for k in range(1, WARM_UP_STEPS + 1):
        car.inputs.set(maneuver_inputs(maneuver, k * dt))
        integ.step()
    _, observer = car_observer(params, maneuver, dt, compiled=compiled)
    for k in range(1, WARM_UP_STEPS + 1):
        observer.update(k * dt, integ.z)


def _child(params_file: str | None, maneuver_file: str | None, dt: float) -> None:
    """The process's target: its exit code says whether the kernels are in the cache (0) or
    not (1; 130 on Ctrl-C, which reaches it with the study). It prints nothing."""
    try:
        start_up_run(params_file, maneuver_file, dt)
    except KeyboardInterrupt:
        raise SystemExit(130) from None
    except Exception:        # noqa: BLE001 - the study's own runs raise it, with their context
        raise SystemExit(1) from None


class KernelWarmUp:
    """The warm-up process of a study (module docstring).

    Parameters
    ----------
    params_file, maneuver_file
        The study's parameter and maneuver files (None: the defaults).
    dt
        The study's step, s.
    simulated_s
        The prototype run's simulated time, s (below :data:`MIN_SIMULATED_S`, :meth:`start`
        does nothing).
    """

    def __init__(self, params_file: str | Path | None, maneuver_file: str | Path | None, dt: float,
                 simulated_s: float) -> None:
        self._args = (None if params_file is None else str(params_file),
                      None if maneuver_file is None else str(maneuver_file), float(dt))
        self._worth_it = simulated_s >= MIN_SIMULATED_S
        self._process: multiprocessing.process.BaseProcess | None = None

    @property
    def started(self) -> bool:
        return self._process is not None

    def start(self) -> None:
        """Start the process (once; a second call, or one for a short run, does nothing)."""
        if self._process is None and self._worth_it:
            # spawn: a fresh interpreter (a fork would copy this process's numba and BLAS state)
            self._process = multiprocessing.get_context("spawn").Process(
                target=_child, args=self._args, name="kernel-warm-up", daemon=True)
            self._process.start()

    def wait(self) -> str | None:
        """Wait for the process, if started; returns what to tell the user (None if not started)."""
        if self._process is None:
            return None
        t0 = time.perf_counter()
        self._process.join()
        waited = time.perf_counter() - t0
        code = self._process.exitcode
        if code == 0:
            return f"kernels: compiled (or loaded from the cache) beside the prototype; waited {waited:.1f} s"
        return f"kernels: the compilation beside the prototype failed (exit code {code}); they compile now"
