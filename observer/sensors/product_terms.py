"""Sensors as sums of products of two affine forms: the form the compiled path reads them in.

Every kind of :mod:`observer.sensors.kinds` is, channel by channel::

    h_i = sum_t (a_t . x_alpha(t) + a0_t) (b_t . x_beta(t) + b0_t),    x_0 = q, x_1 = qd, x_2 = qdd

over the terms ``t`` of channel i. A coordinate is ``e_k . q`` times the constant 1 (``b_t =
0``, ``b0_t = 1``); a gyro component is a sum of three products of a q and a qd coordinate;
an accelerometer component of a q coordinate and ``C_P qdd - g``; a rack's travel of two
affine forms in q. The partials follow term by term::

    dh_i/dx_alpha += a_t (b_t . x_beta + b0_t),      dh_i/dx_beta += b_t (a_t . x_alpha + a0_t)

:func:`product_table` stacks the terms of the sensors of a sample (in the sample's order) as
arrays; :func:`evaluate_products` (numba) gives ``h`` and ``h_q``, ``h_qd``, ``h_qdd`` of all
their channels in one call. :func:`observer.sensors.measurement.stack_measurement` then
applies the chain rule to C1, C2 once for the whole sample. A sensor without a
``product_terms`` method (one written by a user in Python) has no table: the observer reads
it through its own ``output`` and ``partials``, and says so once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from numba import njit

import observer.kernel_cache  # noqa: F401  (the stamp over every kernel source, before the first njit)

#: which vector a factor reads: x_0 = q, x_1 = qd, x_2 = qdd
Q, QD, QDD = 0, 1, 2


class ProductTerm(NamedTuple):
    """``(a . x_alpha + a0) (b . x_beta + b0)`` added to channel ``channel`` of its sensor."""

    channel: int
    a: np.ndarray
    a0: float
    alpha: int
    b: np.ndarray
    b0: float
    beta: int


def unit(n: int, index: int) -> np.ndarray:
    """``e_index`` of length n."""
    e = np.zeros(n)
    e[index] = 1.0
    return e


def linear_term(channel: int, a: np.ndarray, a0: float, alpha: int) -> ProductTerm:
    """``a . x_alpha + a0`` as a product with the constant 1."""
    return ProductTerm(channel, np.asarray(a, dtype=float), float(a0), alpha, np.zeros(len(a)), 1.0, Q)


class ProductTable(NamedTuple):
    """The terms of a sample's sensors as arrays (:func:`evaluate_products`' arguments)."""

    channel: np.ndarray     # (T,) int: the row of each term in the stacked channels
    a: np.ndarray           # (T, n)
    a0: np.ndarray          # (T,)
    alpha: np.ndarray       # (T,) int
    b: np.ndarray           # (T, n)
    b0: np.ndarray          # (T,)
    beta: np.ndarray        # (T,) int
    channels: int           # m, the stacked channels


def has_product_terms(sensor) -> bool:
    """Whether the compiled path can read ``sensor`` (it gives its ``product_terms``)."""
    return callable(getattr(sensor, "product_terms", None))


def product_table(sensors: Mapping[str, object], names: Sequence[str]) -> ProductTable:
    """The terms of the sensors ``names`` stacked in that order (each must have ``product_terms``)."""
    rows: list[ProductTerm] = []
    offset = 0
    for name in names:
        sensor = sensors[name]
        for term in sensor.product_terms():
            if not 0 <= term.channel < sensor.info.size:
                raise ValueError(f"sensor {name!r}: a product term names channel {term.channel}, "
                                 f"the sensor has {sensor.info.size}")
            rows.append(term._replace(channel=term.channel + offset))
        offset += sensor.info.size
    if not rows:
        raise ValueError(f"sensors {list(names)} give no product terms")
    c = np.ascontiguousarray
    return ProductTable(np.array([r.channel for r in rows], dtype=np.int64), c(np.vstack([r.a for r in rows])),
                        np.array([r.a0 for r in rows]), np.array([r.alpha for r in rows], dtype=np.int64),
                        c(np.vstack([r.b for r in rows])), np.array([r.b0 for r in rows]),
                        np.array([r.beta for r in rows], dtype=np.int64), offset)


def read_coordinates(table: ProductTable, levels: Sequence[int]) -> np.ndarray:
    """The coordinates whose partials ``dh/dx_level`` the terms of ``table`` can make nonzero,
    over ``levels`` (Q, QD, QDD): the columns of a factor's coefficients that read that level."""
    read = np.zeros(table.a.shape[1], dtype=bool)
    for level in levels:
        read |= np.any(table.a[table.alpha == level] != 0.0, axis=0)
        read |= np.any(table.b[table.beta == level] != 0.0, axis=0)
    return np.flatnonzero(read)


@njit(cache=True)
def evaluate_products(channel, a, a0, alpha, b, b0, beta, m, q, qd, qdd):
    """``h`` (m,) and the partials ``(h_q, h_qd, h_qdd)`` as one (3, m, n) array (module docstring).

    ``qdd`` is read only by terms with a factor in it (zeros will do for sensors of level < 2).
    """
    n = q.size
    x = np.empty((3, n))
    x[0] = q
    x[1] = qd
    x[2] = qdd
    h = np.zeros(m)
    partials = np.zeros((3, m, n))
    for t in range(channel.size):
        xa, xb = x[alpha[t]], x[beta[t]]
        fa, fb = a0[t], b0[t]
        for j in range(n):
            fa += a[t, j] * xa[j]
            fb += b[t, j] * xb[j]
        row = channel[t]
        h[row] += fa * fb
        for j in range(n):
            partials[alpha[t], row, j] += a[t, j] * fb
            partials[beta[t], row, j] += b[t, j] * fa
    return h, partials
