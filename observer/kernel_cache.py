"""Where numba keeps the compiled kernels, and when it must compile them again.

numba's disk cache (``cache=True``) checks a compiled function against its own source file
only: a kernel that calls a kernel of another file (the step calls the kinematics, the
kinematics the constraints, the tire kernel the tire law of :mod:`vehicle.tire`) would keep
running the old code of that file after an edit or an upgrade. Here the stamp of every
kernel is a hash of ALL the sources the kernels are built from (:data:`KERNEL_SOURCES`), so
that a change in any of them recompiles every kernel. The caches stay where numba would
put them (``NUMBA_CACHE_DIR`` if set, else the package's ``__pycache__``, else the
user-wide cache folder); only the stamp is ours.

Importing this module installs the locators (:func:`install`); the compiled modules import
it before their first ``@njit(cache=True)``.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from numba.core import caching

_OBSERVER = Path(__file__).resolve().parent
_VEHICLE = _OBSERVER.parent / "vehicle"

#: every source the compiled kernels are built from (a folder: its ``*.py``);
#: tests/test_kernel_cache.py checks that each module with cached kernels is here
KERNEL_SOURCES = (
    _OBSERVER / "natural" / "compiled",
    _OBSERVER / "compiled_trapezoidal.py",
    _OBSERVER / "filters" / "riccati_kernels.py",
    _OBSERVER / "filters" / "gated_measurement_kernel.py",
    _OBSERVER / "filters" / "coordinate_update_kernel.py",
    _OBSERVER / "filters" / "sample_update_kernel.py",
    _OBSERVER / "filters" / "van_loan_kernel.py",
    _OBSERVER / "car" / "tire_kernel.py",
    _OBSERVER / "kernel_cache.py",
    _OBSERVER / "natural" / "newton_rule.py",
    _OBSERVER / "natural" / "step_prediction.py",
    _OBSERVER / "sensors" / "product_terms.py",
    _VEHICLE / "tire.py",
)


def kernel_files() -> tuple[Path, ...]:
    """The files of :data:`KERNEL_SOURCES` (a folder stands for its ``*.py``), sorted."""
    files: list[Path] = []
    for source in KERNEL_SOURCES:
        files += sorted(source.glob("*.py")) if source.is_dir() else [source]
    return tuple(sorted(set(files)))


def kernel_source_hash() -> str:
    """sha256 over the file names and contents of :func:`kernel_files` (re-read when one changes)."""
    stats = tuple((str(f), f.stat().st_mtime_ns, f.stat().st_size) for f in kernel_files())
    return _hash(stats)


@functools.lru_cache(maxsize=8)
def _hash(stats: tuple) -> str:
    h = hashlib.sha256()
    for name, _, _ in stats:
        path = Path(name)
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _is_kernel_file(py_file: str) -> bool:
    return Path(py_file).resolve() in kernel_files()


class _ProjectStamp:
    """The stamp of a kernel: the hash of every kernel source, not of its own file alone."""

    def get_source_stamp(self):
        return kernel_source_hash()

    @classmethod
    def from_function(cls, py_func, py_file):
        if not _is_kernel_file(py_file):
            return None
        return super().from_function(py_func, py_file)


def _numba(name: str):
    """A class of numba's caching module by its public name (numba >= 0.62) or its older private one."""
    return getattr(caching, name, None) or getattr(caching, f"_{name}")


class UserProvidedKernelLocator(_ProjectStamp, _numba("UserProvidedCacheLocator")):
    """``NUMBA_CACHE_DIR``, with the project's stamp."""


class InTreeKernelLocator(_ProjectStamp, _numba("InTreeCacheLocator")):
    """The package's ``__pycache__``, with the project's stamp."""


class UserWideKernelLocator(_ProjectStamp, _numba("UserWideCacheLocator")):
    """The user-wide cache folder (a package installed read-only), with the project's stamp."""


LOCATORS = (UserProvidedKernelLocator, InTreeKernelLocator, UserWideKernelLocator)


def install() -> None:
    """Put the project's locators first in numba's list (once); other functions keep numba's."""
    classes = _numba("CacheImpl")._locator_classes
    if classes[:len(LOCATORS)] != list(LOCATORS):
        classes[:0] = list(LOCATORS)


install()
