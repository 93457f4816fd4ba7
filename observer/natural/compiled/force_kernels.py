"""Compiled force elements: one kernel per element kind, called through first-class functions.

Every kernel has the signature :data:`FORCE_KERNEL_SIGNATURE`,
``kernel(qforce, q, qd, inputs, fdata, idata)``: it adds its elements' generalized forces
to ``qforce``. ``fdata`` and ``idata`` are the kind's own constants (laid out by its
``compiled`` class method), ``idata[0]`` is the offset of its time-dependent values in
``inputs`` (evaluated in Python once per instant, e.g. an axle torque ``T(t)``). A kind
outside this library (the car's tires) brings its own kernel with the same signature, so
that :func:`applied_forces` adds them all in one compiled call without knowing them.

The kinds of :mod:`observer.natural.forces`, with their laws:

* :func:`spring_damper_kernel`: ``d = a - b`` as one linear expression,
  ``F = preload + k (L0 - L) - c dL/dt``, ``Q += C^T (F d / L)``;
* :func:`coordinate_difference_kernel`: ``Q[l] -= k (q_l - q_r)``, ``Q[r] += k (q_l - q_r)``;
* :func:`axle_torque_kernel`: ``T(t) e`` on a body, ``Q[v_i] += 1/2 T e x v_i``, minus
  the same on the reaction body.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import NamedTuple

import math

import numpy as np
from numba import njit
from numba.core.errors import NumbaExperimentalFeatureWarning

#: the signature of every force kernel: (qforce, q, qd, inputs, fdata, idata)
FORCE_KERNEL_SIGNATURE = "void(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], int64[::1])"

# first-class function objects are what lets a kind bring its own kernel; numba calls the
# feature experimental and says so once per process
warnings.filterwarnings("ignore", category=NumbaExperimentalFeatureWarning)


class CompiledForce(NamedTuple):
    """One kind's elements for :func:`applied_forces`.

    ``idata[0]`` is left for the offset of the kind's time inputs (set on assembly);
    ``inputs(t)`` returns the kind's ``n_inputs`` time-dependent values (None: none).
    """

    kernel: Callable
    fdata: np.ndarray
    idata: np.ndarray
    n_inputs: int = 0
    inputs: Callable[[float], Sequence[float]] | None = None


@njit(FORCE_KERNEL_SIGNATURE, cache=True)
def spring_damper_kernel(qforce, q, qd, inputs, fdata, idata):
    """Point spring-dampers; idata ``[offset, count, (terms, starts...)...]``,
    fdata ``[(k, c, preload, L0, const xyz, coefs...)...]``."""
    count = idata[1]
    pi, pf = 2, 0
    for _ in range(count):
        terms = idata[pi]
        k, c, preload, length0 = fdata[pf], fdata[pf + 1], fdata[pf + 2], fdata[pf + 3]
        dx, dy, dz = fdata[pf + 4], fdata[pf + 5], fdata[pf + 6]
        rx = ry = rz = 0.0
        for t in range(terms):
            s, coef = idata[pi + 1 + t], fdata[pf + 7 + t]
            dx += coef * q[s]
            dy += coef * q[s + 1]
            dz += coef * q[s + 2]
            rx += coef * qd[s]
            ry += coef * qd[s + 1]
            rz += coef * qd[s + 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        ux, uy, uz = dx / length, dy / length, dz / length
        force = preload + k * (length0 - length) - c * (ux * rx + uy * ry + uz * rz)
        for t in range(terms):
            s, coef = idata[pi + 1 + t], fdata[pf + 7 + t]
            qforce[s] += coef * force * ux
            qforce[s + 1] += coef * force * uy
            qforce[s + 2] += coef * force * uz
        pi += 1 + terms
        pf += 7 + terms


@njit(FORCE_KERNEL_SIGNATURE, cache=True)
def coordinate_difference_kernel(qforce, q, qd, inputs, fdata, idata):
    """Springs on coordinate differences; idata ``[offset, count, (left, right)...]``, fdata ``[k...]``."""
    for e in range(idata[1]):
        left, right = idata[2 + 2 * e], idata[3 + 2 * e]
        f = fdata[e] * (q[left] - q[right])
        qforce[left] -= f
        qforce[right] += f


@njit(cache=True)
def _add_torque(qforce, q, axes0, axes1, axes2, tx, ty, tz):
    for s in (axes0, axes1, axes2):
        vx, vy, vz = q[s], q[s + 1], q[s + 2]
        qforce[s] += 0.5 * (ty * vz - tz * vy)
        qforce[s + 1] += 0.5 * (tz * vx - tx * vz)
        qforce[s + 2] += 0.5 * (tx * vy - ty * vx)


@njit(FORCE_KERNEL_SIGNATURE, cache=True)
def axle_torque_kernel(qforce, q, qd, inputs, fdata, idata):
    """Torques ``T(t) e``; idata ``[offset, count, (axis, body axes x3, reaction axes x3 or -1)...]``."""
    offset = idata[0]
    for e in range(idata[1]):
        base = 2 + 7 * e
        axis = idata[base]
        torque = inputs[offset + e]
        tx, ty, tz = torque * q[axis], torque * q[axis + 1], torque * q[axis + 2]
        _add_torque(qforce, q, idata[base + 1], idata[base + 2], idata[base + 3], tx, ty, tz)
        if idata[base + 4] >= 0:
            _add_torque(qforce, q, idata[base + 4], idata[base + 5], idata[base + 6], -tx, -ty, -tz)


@njit(FORCE_KERNEL_SIGNATURE, cache=True)
def no_force_kernel(qforce, q, qd, inputs, fdata, idata):
    """Adds nothing (the kernel of a system without force elements)."""


@njit(cache=True)
def applied_forces(cs, inputs, q, qd):
    """``Q(q, qd, t)``: the gravity forces plus every kind's kernel, inputs at t
    (``cs``: :class:`~observer.natural.compiled.layout.CompiledSystem`)."""
    qforce = cs.gravity_force.copy()
    kernels, fdata, idata = cs.kernels, cs.fdata, cs.idata
    for k in range(len(kernels)):
        kernels[k](qforce, q, qd, inputs, fdata[k], idata[k])
    return qforce
