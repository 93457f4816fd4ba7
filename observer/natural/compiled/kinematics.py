"""A :class:`~observer.natural.matrix_r.MatrixR` whose kinematics and projections run compiled.

:class:`CompiledMatrixR` keeps the reference's interface, counters and errors and answers
every problem with the kernels of :mod:`observer.natural.compiled.kinematic_kernels`; the
state's ``factor`` is a :class:`BlockFactor` of ``Phi_d`` (block triangular order). What it
cannot take, :func:`compiled_kinematics` hands back to the reference with a warning.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from observer.natural.compiled import kinematic_kernels as kk
from observer.natural.compiled import sensitivity_kernels as sk
from observer.natural.compiled.constraint_kernels import solve_blocks
from observer.natural.compiled.force_kernels import applied_forces
from observer.natural.compiled.layout import (
    CompiledSystem, ForceArrays, SystemArrays, UnsupportedSystemError, compiled_system, force_arrays, system_arrays,
)
from observer.natural.compiled.step_kernel import warm_up_step
from observer.natural.matrix_r import KinematicState, MatrixR, PositionProblemError


class CompiledPathWarning(UserWarning):
    """The compiled path cannot take a system: it runs on the reference path instead."""


class BlockFactor:
    """The block LU of ``Phi_d`` at one configuration; :meth:`solve` gives ``Phi_d^{-1} b``."""

    __slots__ = ("system", "lu", "piv", "lower")

    def __init__(self, system: CompiledSystem, lu: np.ndarray, piv: np.ndarray, lower: np.ndarray) -> None:
        self.system, self.lu, self.piv, self.lower = system, lu, piv, lower

    @classmethod
    def empty(cls, system: CompiledSystem, arrays: SystemArrays) -> BlockFactor:
        return cls(system, np.zeros(arrays.block_data[-1]), np.zeros(arrays.id.size, dtype=np.int64),
                   np.zeros(arrays.lower_row.size))

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        b = np.asarray(rhs, dtype=float)
        if b.shape[:1] != self.piv.shape:   # the kernel does not check bounds
            raise ValueError(f"right-hand side of shape {b.shape} for a Phi_d of size {self.piv.size}")
        b2 = np.ascontiguousarray(b.reshape(b.shape[0], -1))
        out = np.empty_like(b2)
        solve_blocks(self.system, self.lu, self.piv, self.lower, b2, out)
        return out.reshape(b.shape)


@dataclass
class CompiledMatrixR(MatrixR):
    """:class:`~observer.natural.matrix_r.MatrixR` on compiled kernels (module docstring).

    Raises
    ------
    UnsupportedSystemError
        From :func:`~observer.natural.compiled.layout.system_arrays` and
        :func:`~observer.natural.compiled.layout.force_arrays` when the system is outside
        the compiled path (use :func:`compiled_kinematics` for the fallback).
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        self.arrays = system_arrays(self)
        self._force_count = len(self.system.forces)
        self.forces: ForceArrays = force_arrays(self.system.forces)
        self.compiled = compiled_system(self.arrays, self.forces)
        self._last_factor = None
        # what the kernels take where there is no factorization yet: read, never written
        # (solve_position copies a factorization before it factors anew)
        self._no_factor = BlockFactor.empty(self.compiled, self.arrays)
        self._time_key: float | None = None
        self.warm_up()

    def warm_up(self) -> None:
        """Run every kernel once at the design configuration (zero inputs), so that numba
        compiles them (or loads them from its cache) now and not inside a timed step."""
        a = self.arrays
        q0 = self.system.coordinates.initial_vector()
        z0, zd0 = q0[a.iz], np.zeros(a.iz.size)
        drive, inputs = np.zeros(a.driver_rows.size), np.zeros(self.forces.n_inputs)
        empty = BlockFactor.empty(self.compiled, a)
        try:
            out = kk.kinematics(self.compiled, q0, z0, zd0, drive, drive, drive, empty.lu, empty.piv, empty.lower,
                                False, self.tol, self.max_iter)
            q, qd, c, r = out[3:7]
            # Eq. (5) alone, as with_velocity makes it (a retried step's trial state)
            kk.acceleration_offset(self.compiled, q, qd, drive, *out[7:10])
            kk.project(self.compiled, r, c, applied_forces(self.compiled, inputs, q, qd))
            kk.moved_velocity(self.compiled, q, qd, r, zd0, zd0)
            warm_up_step(self.compiled, q, qd, c, r, np.ascontiguousarray(q[a.iz]), drive, inputs, empty)
        except (ValueError, ArithmeticError):
            pass    # the values do not matter here, only that every kernel was compiled

    def warm_up_sensitivities(self, state: KinematicState) -> None:
        """Compile (or load) the sensitivity kernels now, at ``state``: for an observer whose
        sensors read velocities or accelerations (the others, and the model, never call them)."""
        v = self.velocity_sensitivity(state)
        self.acceleration_sensitivities(state, np.zeros(self.n_independent), v)

    # ---------------------------------------------------------------- time inputs
    def _inputs_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The drivers' ``f, df/dt, d2f/dt2`` and the force elements' inputs at t.

        The drivers are read once per distinct t, as the reference's constraints read them
        (:meth:`~observer.natural.constraints.QuadraticConstraints._drive`); the force
        elements' inputs at every call, as the reference's elements do (inputs set anew for
        the same instant are seen).
        """
        if t != self._time_key:
            values = self.system.quadratic.driver_values(t)    # in the order of arrays.driver_rows
            self._drive_values = (values[0], values[1], values[2])
            self._time_key = t
        return (*self._drive_values, self.forces.inputs(t))

    # ---------------------------------------------------------------- linear algebra
    @staticmethod
    def _solve(factor, rhs: np.ndarray) -> np.ndarray:
        if isinstance(factor, BlockFactor):
            return factor.solve(rhs)
        return MatrixR._solve(factor, rhs)

    # ---------------------------------------------------------------- problems
    def solve_position(self, q_guess: np.ndarray, z: np.ndarray, t: float) -> tuple[np.ndarray, int]:
        """As :meth:`MatrixR.solve_position` (modified Newton from the last factorization)."""
        drive = self._inputs_at(t)[0]
        last = self._last_factor if isinstance(self._last_factor, BlockFactor) else self._no_factor
        self.counters["position_solves"] += 1
        status, it, factorizations, q, res = kk.solve_position(
            self.compiled, np.ascontiguousarray(q_guess, dtype=float), np.ascontiguousarray(z, dtype=float), drive,
            last.lu, last.piv, last.lower, isinstance(self._last_factor, BlockFactor), self.tol, self.max_iter)
        self.counters["factorizations"] += factorizations
        if status == kk.CONVERGED:
            self.counters["position_iterations"] += it
            return q, it
        self.raise_position_error(t, res, z, singular=status == kk.SINGULAR)

    def kinematics(self, q_guess: np.ndarray, z: np.ndarray, zd: np.ndarray, t: float) -> KinematicState:
        """As :meth:`MatrixR.kinematics` (the position problem from the last factorization,
        then Eqs. 4-5 at its solution), in one compiled call (:func:`~observer.natural.compiled.kinematic_kernels.kinematics`)."""
        drive, rate, acc, _ = self._inputs_at(t)
        have = isinstance(self._last_factor, BlockFactor)
        last = self._last_factor if have else self._no_factor
        self.counters["position_solves"] += 1
        z = np.ascontiguousarray(z, dtype=float)
        status, it, factorizations, q, qd, c, r, lu, piv, lower, res = kk.kinematics(
            self.compiled, np.ascontiguousarray(q_guess, dtype=float), z, np.ascontiguousarray(zd, dtype=float),
            drive, rate, acc, last.lu, last.piv, last.lower, have, self.tol, self.max_iter)
        self.counters["factorizations"] += factorizations
        solved = status == kk.CONVERGED or (status == kk.SINGULAR and bool(np.max(np.abs(res), initial=0.0) < self.tol))
        if not solved:
            self.raise_position_error(t, res, z, singular=status == kk.SINGULAR)
        self.counters["position_iterations"] += it
        if status != kk.CONVERGED:     # the position problem solved, Phi_d singular at its solution
            raise np.linalg.LinAlgError(f"Phi_d is singular at t = {t:.6f} s")
        factor = BlockFactor(self.compiled, lu, piv, lower)
        self._last_factor = factor
        return KinematicState(t, q, qd, c, r, it, factor)

    def raise_position_error(self, t: float, res: np.ndarray, z: np.ndarray, singular: bool = False) -> None:
        """Raise :class:`PositionProblemError` as the reference does, from the last residual."""
        worst = int(np.argmax(np.abs(res)))
        err = float(np.max(np.abs(res)))
        what = "a singular Phi_d" if singular else f"max |Phi| = {err:.3e}"
        raise PositionProblemError(
            f"position problem did not converge at t = {t:.6f} s: {what} in "
            f"constraint '{self.system.constraint_labels[worst]}'; independent coordinates "
            f"{ {self.system.coordinates.names[i]: round(float(v), 6) for i, v in zip(self.iz, z)} }"
        )

    def at_configuration(self, q: np.ndarray, zd: np.ndarray, t: float, position_iterations: int = 0
                         ) -> KinematicState:
        """Eqs. (4)-(5) at q, as :meth:`MatrixR.at_configuration`."""
        _, rate, acc, _ = self._inputs_at(t)
        factor = BlockFactor.empty(self.compiled, self.arrays)
        q = np.ascontiguousarray(q, dtype=float)
        self.counters["factorizations"] += 1
        bad, r, qd = kk.velocity_problem(self.compiled, q, np.ascontiguousarray(zd, dtype=float), rate,
                                         factor.lu, factor.piv, factor.lower)
        if bad >= 0:
            raise np.linalg.LinAlgError(f"Phi_d is singular at t = {t:.6f} s (zero pivot at block position {bad})")
        c = kk.acceleration_offset(self.compiled, q, qd, acc, factor.lu, factor.piv, factor.lower)
        return KinematicState(t, q, qd, c, r, position_iterations, factor)

    def with_velocity(self, state: KinematicState, zd: np.ndarray, dz: np.ndarray | None = None) -> KinematicState:
        """As :meth:`MatrixR.with_velocity`."""
        if not isinstance(state.factor, BlockFactor):
            raise ValueError("with_velocity needs a state from kinematics() or at_configuration()")
        zd = np.ascontiguousarray(zd, dtype=float)
        step = np.zeros(self.n_independent) if dz is None else np.ascontiguousarray(dz, dtype=float)
        q, qd = kk.moved_velocity(self.compiled, state.q, state.qd, state.r, zd, step)
        if dz is None:
            q = state.q
        f = state.factor
        c = kk.acceleration_offset(self.compiled, q, qd, self._inputs_at(state.t)[2], f.lu, f.piv, f.lower)
        return KinematicState(state.t, q, qd, c, state.r, 0, f)

    def _with_acceleration_term(self, state: KinematicState) -> KinematicState:
        f = state.factor
        state.c[:] = kk.acceleration_offset(self.compiled, state.q, state.qd, self._inputs_at(state.t)[2],
                                            f.lu, f.piv, f.lower)
        return state

    # ---------------------------------------------------------------- dynamics
    def _follow_force_elements(self) -> None:
        """Lay the force elements out again if one was added after build()."""
        if len(self.system.forces) != self._force_count:
            self.forces = force_arrays(self.system.forces)
            self.compiled = compiled_system(self.arrays, self.forces)
            self._force_count = len(self.system.forces)
            self._time_key = None

    def applied_forces(self, q: np.ndarray, qd: np.ndarray, t: float) -> np.ndarray:
        """``Q(q, qd, t)`` by the compiled force kernels."""
        self._follow_force_elements()
        return applied_forces(self.compiled, self._inputs_at(t)[3], np.ascontiguousarray(q, dtype=float),
                              np.ascontiguousarray(qd, dtype=float))

    def projected(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (6), as :meth:`MatrixR.projected`."""
        return kk.project(self.compiled, state.r, state.c, self.applied_forces(state.q, state.qd, state.t))

    def accelerations(self, state: KinematicState) -> np.ndarray:
        """Eq. (6), as :meth:`MatrixR.accelerations`, in one compiled call
        (:func:`~observer.natural.compiled.kinematic_kernels.accelerations_at`)."""
        self._follow_force_elements()
        _, _, _, inputs = self._inputs_at(state.t)
        zdd, _, ok = kk.accelerations_at(self.compiled, np.ascontiguousarray(state.r, dtype=float),
                                         np.ascontiguousarray(state.c, dtype=float),
                                         np.ascontiguousarray(state.q, dtype=float),
                                         np.ascontiguousarray(state.qd, dtype=float), inputs)
        if not ok:
            raise np.linalg.LinAlgError(
                f"projected mass matrix R^T M R is singular or not positive definite at t = {state.t:.6f} s")
        return zdd

    def velocity_sensitivity(self, state: KinematicState) -> np.ndarray:
        """As :meth:`MatrixR.velocity_sensitivity`, compiled
        (:func:`~observer.natural.compiled.sensitivity_kernels.velocity_sensitivity`)."""
        if not isinstance(state.factor, BlockFactor):
            return super().velocity_sensitivity(state)
        f = state.factor
        return sk.velocity_sensitivity(self.compiled, state.q, state.qd, state.r, f.lu, f.piv, f.lower)

    def leading_blocks(self, coordinates: np.ndarray) -> tuple[int, np.ndarray]:
        """The fewest leading blocks of Phi_d's block triangular order that hold every
        dependent coordinate among ``coordinates``, and the mask of their constraint rows:
        the arguments ``blocks, rows`` of the sensitivity kernels' ``leading_`` forms, for
        sensors that read those coordinates only."""
        a = self.arrays
        position = np.full(a.n, -1, dtype=np.int64)       # each dependent coordinate's place in block order
        position[a.id[a.col_order]] = np.arange(a.id.size)
        places = position[np.asarray(coordinates, dtype=np.int64)]
        places = places[places >= 0]
        blocks = 0 if places.size == 0 else int(np.searchsorted(a.block_offsets, places.max(), side="right"))
        rows = np.zeros(a.m_quadratic + a.angle_theta.size, dtype=np.bool_)
        rows[a.row_order[:a.block_offsets[blocks]]] = True
        return blocks, rows

    def acceleration_sensitivities(self, state: KinematicState, zdd: np.ndarray, v: np.ndarray | None = None
                                   ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`MatrixR.acceleration_sensitivities`, compiled
        (:func:`~observer.natural.compiled.sensitivity_kernels.acceleration_sensitivities`)."""
        if not isinstance(state.factor, BlockFactor):
            return super().acceleration_sensitivities(state, zdd, v)
        if v is None:
            v = self.velocity_sensitivity(state)
        f = state.factor
        qdd = state.r @ np.asarray(zdd, dtype=float) + state.c
        return sk.acceleration_sensitivities(self.compiled, state.q, state.qd, qdd, state.r,
                                             np.ascontiguousarray(v, dtype=float), f.lu, f.piv, f.lower)

    def jacobian_of_accelerations(self, state: KinematicState, eps: float, columns: tuple[int, int] | None = None
                                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Mbar`` and the columns ``columns = (j0, j1)`` (default all) of ``dzdd/dz`` and
        ``dzdd/dw`` at ``state`` by forward differences through the kinematics, in one compiled
        call (:func:`~observer.natural.compiled.kinematic_kernels.jacobian_of_accelerations`)."""
        if not isinstance(state.factor, BlockFactor):
            raise ValueError("jacobian_of_accelerations needs a state from the compiled kinematics")
        j0, j1 = (0, self.n_independent) if columns is None else columns
        _, rate, acc, inputs = self._inputs_at(state.t)
        f = state.factor
        mbar, dz, dw, ok = kk.jacobian_of_accelerations(self.compiled, state.q, state.qd, state.c, state.r, f.lu,
                                                        f.piv, f.lower, rate, acc, inputs, float(eps), int(j0), int(j1))
        if not ok:
            raise np.linalg.LinAlgError(f"Phi_d singular or Mbar not positive definite near t = {state.t:.6f} s")
        return mbar, dz, dw


def compiled_kinematics(kinematics: MatrixR) -> MatrixR:
    """The compiled counterpart of ``kinematics``, or ``kinematics`` itself with a
    :class:`CompiledPathWarning` that says why (redundant constraints, a force element
    without a compiled form)."""
    if isinstance(kinematics, CompiledMatrixR):
        return kinematics
    try:
        return CompiledMatrixR(kinematics.system, tuple(int(i) for i in kinematics.iz), kinematics.tol,
                               kinematics.max_iter)
    except UnsupportedSystemError as exc:
        warnings.warn(f"the compiled path cannot take this system ({exc}); running the reference path",
                      CompiledPathWarning, stacklevel=2)
        return kinematics
