"""``TrapezoidalIntegrator.advance``: the same steps as as many calls of ``step``, to the last bit.

On compiled kinematics ``advance`` chains the step kernel's first tries and falls back to
``step`` for anything else (a stall that refreshes the tangent); on the reference path it is
``step``. Both must leave the integrator and its kinematics where the step-by-step run does:
state, counters, the kinematics' last factorization, and the records of every step.
"""

from __future__ import annotations

import numpy as np
import pytest

from observer.car.inputs import maneuver_inputs
from observer.car.model import build_car
from observer.car.simulate import model_static_state
from observer.integrator import TangentBlocks, TrapezoidalIntegrator
from vehicle.maneuver import load_maneuver
from vehicle.parameters import load_parameters

DT = 1e-3


def _integrator(compiled: bool):
    car = build_car(load_parameters(), compiled=compiled)
    maneuver = load_maneuver()
    car.inputs.set(maneuver_inputs(maneuver, 0.0))
    z = model_static_state(car)
    integ = TrapezoidalIntegrator(car.kinematics, z, np.zeros(z.size), DT)   # the model run's start

    def set_inputs(k: int, t: float) -> None:
        car.inputs.set(maneuver_inputs(maneuver, k * DT))

    return car, integ, set_inputs


def _step_by_step(integ, set_inputs, steps: int) -> list[tuple]:
    out = []
    for _ in range(steps):
        set_inputs(integ.counters["steps"] + 1, integ.t + integ.dt)
        integ.step()
        s = integ.state
        out.append((integ.t, s.q.copy(), s.qd.copy(), s.c.copy(), s.r.copy(), integ.z.copy(), integ.zd.copy(),
                    integ.zdd.copy()))
    return out


def _assert_same(a: TrapezoidalIntegrator, b: TrapezoidalIntegrator) -> None:
    assert a.t == b.t
    for name in ("z", "zd", "zdd"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for name in ("q", "qd", "c", "r"):
        np.testing.assert_array_equal(getattr(a.state, name), getattr(b.state, name))
    assert a.counters == b.counters
    assert a.kinematics.counters == b.kinematics.counters
    assert a._newton_rate == b._newton_rate
    fa, fb = a.state.factor, b.state.factor
    if fa is not None and hasattr(fa, "lu"):        # the compiled state's block factorization
        np.testing.assert_array_equal(fa.lu, fb.lu)
        np.testing.assert_array_equal(fa.piv, fb.piv)
        ka, kb = a.kinematics._last_factor, b.kinematics._last_factor
        np.testing.assert_array_equal(ka.lu, kb.lu)
        np.testing.assert_array_equal(ka.lower, kb.lower)


@pytest.mark.parametrize("compiled, steps", [(True, 120), (False, 6)])
def test_advance_equals_steps_to_the_last_bit(compiled, steps):
    (_, a, set_a), (_, b, set_b) = _integrator(compiled), _integrator(compiled)
    expected = _step_by_step(a, set_a, steps)
    records = b.advance(steps, set_b)
    _assert_same(a, b)
    assert records.t.shape == (steps,) and records.r.shape == (steps,) + b.state.r.shape
    for i, (t, q, qd, c, r, z, zd, zdd) in enumerate(expected):
        assert records.t[i] == t
        for got, want in ((records.q[i], q), (records.qd[i], qd), (records.c[i], c), (records.r[i], r),
                          (records.z[i], z), (records.zd[i], zd), (records.zdd[i], zdd)):
            np.testing.assert_array_equal(got, want)
        state = records.state(i)
        assert state.t == t and np.array_equal(state.q, q)
    # and it goes on from there as step does
    _step_by_step(a, set_a, 3)
    b.advance(3, set_b)
    _assert_same(a, b)


def test_a_stall_inside_advance_is_steps_retry():
    """A tangent far off makes the first try stall: advance hands that step to step, which
    refreshes the tangent; before and after it the first tries go on, all as step by step."""
    (_, a, set_a), (_, b, set_b) = _integrator(True), _integrator(True)
    _step_by_step(a, set_a, 2)
    b.advance(2, set_b)
    for integ in (a, b):
        good = integ._stiffness
        integ._stiffness = TangentBlocks(50.0 * good.rkr, 50.0 * good.rcr)
    refreshes = a.counters["tangent_evaluations"]
    _step_by_step(a, set_a, 30)
    b.advance(30, set_b)
    assert a.counters["tangent_evaluations"] > refreshes        # the stall was there, and refreshed
    _assert_same(a, b)


def test_an_error_inside_advance_leaves_the_last_step_made():
    (_, a, set_a), (_, b, set_b) = _integrator(True), _integrator(True)
    _step_by_step(a, set_a, 7)

    def failing(k: int, t: float) -> None:
        if k == 8:
            raise RuntimeError(f"no inputs for step {k}")
        set_b(k, t)

    with pytest.raises(RuntimeError, match="step 8"):
        b.advance(20, failing)
    _assert_same(a, b)
    assert b.state.t == b.t
    np.testing.assert_array_equal(b.state.q[b.kinematics.iz], b.z)


def test_advance_counts_and_bad_counts():
    _, integ, set_inputs = _integrator(True)
    records = integ.advance(0, set_inputs)
    assert records.t.size == 0 and integ.counters["steps"] == 0
    with pytest.raises(ValueError, match="steps = -1"):
        integ.advance(-1, set_inputs)
