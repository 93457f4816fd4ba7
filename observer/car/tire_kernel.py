"""The tire law of :mod:`vehicle.tire` in compiled code: the same source, a third arithmetic.

:func:`vehicle.tire.tire_expressions` is written against :class:`vehicle.tire.TireMath`;
here it is compiled by numba with :data:`COMPILED_MATH`, a numba type whose methods are
``math.sqrt``, ``math.atan``, ``math.tanh``, ``max`` and the contact indicator, and with the
tire data as a named tuple of floats. :func:`tire_kernel` is the force kernel
(:data:`~observer.natural.compiled.force_kernels.FORCE_KERNEL_SIGNATURE`) of
:class:`~observer.car.tire_force.WheelTire`: for each wheel the centre p and its velocity,
the spin axis e and ``omega = 1/2 sum_i v_i x dv_i/dt`` go into the law, and the wrench
(F, M) at the centre is added as ``Q[r0] += F``, ``Q[v_i] += 1/2 M x v_i``.
"""

from __future__ import annotations

import dataclasses
import math
from collections import namedtuple

from numba import njit, types
from numba.core.imputils import lower_constant
from numba.extending import NativeValue, models, overload_method, register_model, typeof_impl, unbox

from observer.natural.compiled.force_kernels import FORCE_KERNEL_SIGNATURE
from vehicle.parameters import TireData
from vehicle.tire import tire_expressions

TIRE_FIELDS = tuple(f.name for f in dataclasses.fields(TireData))
#: the tire data as numba sees it: the fields of TireData, in order, as floats
CompiledTireData = namedtuple("CompiledTireData", TIRE_FIELDS)
if len(TIRE_FIELDS) != 10:   # tire_kernel unpacks ten floats
    raise ImportError(f"tire_kernel expects 10 TireData fields, found {len(TIRE_FIELDS)}: {TIRE_FIELDS}")


class CompiledMath:
    """:class:`vehicle.tire.TireMath` for compiled code (its methods exist only inside numba)."""


#: the instance the compiled law is called with
COMPILED_MATH = CompiledMath()


class _CompiledMathType(types.Dummy):
    def __init__(self) -> None:
        super().__init__(name="CompiledMath")


_COMPILED_MATH_TYPE = _CompiledMathType()


@typeof_impl.register(CompiledMath)
def _typeof_compiled_math(val, c):
    return _COMPILED_MATH_TYPE


register_model(_CompiledMathType)(models.OpaqueModel)


@lower_constant(_CompiledMathType)
def _lower_compiled_math(context, builder, ty, pyval):
    return context.get_dummy_value()


@unbox(_CompiledMathType)
def _unbox_compiled_math(typ, obj, c):
    return NativeValue(c.context.get_dummy_value())


@overload_method(_CompiledMathType, "sqrt")
def _sqrt(self, x):
    return lambda self, x: math.sqrt(x)


@overload_method(_CompiledMathType, "atan")
def _atan(self, x):
    return lambda self, x: math.atan(x)


@overload_method(_CompiledMathType, "tanh")
def _tanh(self, x):
    return lambda self, x: math.tanh(x)


@overload_method(_CompiledMathType, "maximum")
def _maximum(self, a, b):
    return lambda self, a, b: a if a > b else b


@overload_method(_CompiledMathType, "positive")
def _positive(self, x):
    return lambda self, x: 1.0 if x > 0.0 else 0.0


# not cached on its own: its cache would sit beside vehicle/tire.py, shared by every module that
# compiles the law; it is cached as part of tire_kernel
_compiled_law = njit(tire_expressions)


@njit(FORCE_KERNEL_SIGNATURE, cache=True)
def tire_kernel(qforce, q, qd, inputs, fdata, idata):
    """Wheels on one set of tire data; idata ``[offset, count, (origin, spin axis, v1, v2, v3)...]``,
    fdata the :data:`TIRE_FIELDS` in order."""
    tire = CompiledTireData(fdata[0], fdata[1], fdata[2], fdata[3], fdata[4], fdata[5], fdata[6], fdata[7],
                            fdata[8], fdata[9])
    for k in range(idata[1]):
        base = 2 + 5 * k
        o, e = idata[base], idata[base + 1]
        if q[e] * q[e] + q[e + 1] * q[e + 1] < 1e-18:
            raise ValueError("a wheel spin axis is normal to the road: tire law undefined")
        wx = wy = wz = 0.0
        for i in range(3):
            s = idata[base + 2 + i]
            wx += q[s + 1] * qd[s + 2] - q[s + 2] * qd[s + 1]
            wy += q[s + 2] * qd[s] - q[s] * qd[s + 2]
            wz += q[s] * qd[s + 1] - q[s + 1] * qd[s]
        force, moment, _, _, _, _ = _compiled_law(
            (q[o], q[o + 1], q[o + 2]), (qd[o], qd[o + 1], qd[o + 2]), (q[e], q[e + 1], q[e + 2]),
            (0.5 * wx, 0.5 * wy, 0.5 * wz), tire, COMPILED_MATH)
        qforce[o] += force[0]
        qforce[o + 1] += force[1]
        qforce[o + 2] += force[2]
        mx, my, mz = moment
        for i in range(3):
            s = idata[base + 2 + i]
            vx, vy, vz = q[s], q[s + 1], q[s + 2]
            qforce[s] += 0.5 * (my * vz - mz * vy)
            qforce[s + 1] += 0.5 * (mz * vx - mx * vz)
            qforce[s + 2] += 0.5 * (mx * vy - my * vx)
