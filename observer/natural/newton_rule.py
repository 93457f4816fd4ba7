"""The stopping rule of a simplified Newton-Raphson, one correction at a time.

A pure function on floats, with no numpy and no numba in it, so that the reference
Newton (:func:`observer.trapezoidal.newton`) and the compiled step kernel
(:mod:`observer.natural.compiled.step_kernel`, which compiles this source) decide alike.

With an approximate tangent the iteration contracts linearly, ``|e_k| ~ theta |e_{k-1}|``,
so the error left after the correction ``dx_k`` is about ``theta / (1 - theta) |dx_k|``
(Hairer and Wanner's rule); ``theta`` is the ratio of the last two corrections, and at the
first correction the caller's estimate ``first_theta``.
"""

from __future__ import annotations

#: newton_verdict's answers
CONTINUE, CONVERGED, STALLED = 0, 1, 2


def newton_verdict(it: int, size: float, previous: float, first_theta: float,
                   contraction_limit: float) -> tuple[int, float]:
    """What to do after correction ``it`` (1, 2, ...), whose size in units of the tolerance is ``size``.

    ``previous``: the size of the correction before (ignored at ``it = 1``). Converged when
    the leftover estimate ``theta / (1 - theta) size`` is at most 1; stalled when, from the
    second correction on, a correction shrinks by less than ``contraction_limit``.

    Returns
    -------
    verdict, observed
        :data:`CONTINUE`, :data:`CONVERGED` or :data:`STALLED`, and the observed ratio
        ``size / previous`` (-1 at the first correction, which observes none).
    """
    if it > 1:
        observed = size / previous
        theta = min(observed, 0.5)
    else:
        observed = -1.0
        theta = first_theta
    if size * theta / (1.0 - theta) <= 1.0:
        return CONVERGED, observed
    if it > 1 and observed > contraction_limit:
        return STALLED, observed
    return CONTINUE, observed
