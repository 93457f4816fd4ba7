"""The compiled fast path of the natural-coordinate library (numba).

:mod:`observer.natural.compiled.layout` turns a built
:class:`~observer.natural.multibody.MultibodySystem` and its
:class:`~observer.natural.matrix_r.MatrixR` into flat arrays (constraint terms, the block
triangular order of ``Phi_d``, the sparse mass matrix, force elements);
:mod:`observer.natural.compiled.kernels` evaluates the kinematic problems and the
projected dynamics on them in compiled code; :class:`~observer.natural.compiled.kinematics.CompiledMatrixR`
is a :class:`~observer.natural.matrix_r.MatrixR` that calls them. The numpy code stays the
reference: tests hold the two equal.
"""

# before any kernel is compiled or loaded: numba's cache stamps over every kernel source
import observer.kernel_cache  # noqa: E402,F401
