"""The EKF's compiled kernels that need no model, compiled (or loaded from numba's cache) ahead.

:func:`compile_filter_kernels` calls, on placeholder arrays, the kernels an
:class:`~observer.filters.ekf.EKFObserver` of continuous measurements calls from Python
besides those of its model: the innovation, gate and Riccati step
(:func:`~observer.filters.gated_measurement_kernel.gated_measurement`), the Lyapunov flow of
a refresh (:func:`~observer.filters.van_loan_kernel.lyapunov_transition`) and the test of P
(:func:`~observer.natural.compiled.dense_kernels.is_positive_definite`), with arguments of the
types the observer passes, so that they are the very specializations it uses
(``tests/test_kernel_warm_up.py`` holds that). Nothing of a car is built: a second process
can compile these while the first compiles the model's kernels
(:mod:`studies.kernel_warm_up`).
"""

from __future__ import annotations

import numpy as np

from observer.filters.gated_measurement_kernel import gated_measurement
from observer.filters.van_loan_kernel import lyapunov_transition
from observer.natural.compiled.dense_kernels import is_positive_definite


def compile_filter_kernels() -> None:
    """Compile the kernels of the module docstring. numba specializes a kernel on the types
    of its arguments (dtype, dimensions, layout), not on their sizes: one state of size 2
    stands for any."""
    n_z = 1
    p, zeros, none = np.eye(2 * n_z), np.zeros(n_z), np.zeros(0)
    # a sample with no channel: the arguments of EKFObserver._gated_measurement, by type
    gated_measurement(p, p, p, p, none, none, np.zeros((0, n_z)), np.zeros((0, n_z)), False, np.zeros((0, 0)),
                      zeros, zeros, float(np.inf), 1e-3, 1.0, float(np.inf), float(np.inf), 0.5)
    lyapunov_transition(np.zeros_like(p), p, 1e-3)
    is_positive_definite(p)
