"""The Exudyn prototype's run, cached on disk for the studies that replay it.

:func:`prototype_run` returns the prototype's run on a maneuver, from the cache folder
when an entry of the same inputs is there and intact, else by running the prototype
(and storing the run). An entry is two files named by the first 16 hex digits of the key
(:func:`cache_key`: the parameter and maneuver files, the step, the end time, the code
of ``vehicle/`` and the entry format, :data:`FORMAT`):

* ``prototype-<key>.npz``: the run (:meth:`vehicle.run.VehicleRun.save_npz`);
* ``prototype-<key>.key``: JSON with the whole key and the sha256 of the ``.npz`` bytes.

Both are written under a temporary name in the cache folder and moved into place with
``os.replace``, so that no reader ever sees a half-written file; writers and readers of
one key take an exclusive or a shared ``flock`` on ``prototype-<key>.lock``, so that the
pair always belongs together (two processes that compute the same key at once both end
with a valid entry: the last one's). An entry whose ``.npz`` does not match its checksum
(truncated, corrupt), whose key file is missing or unreadable, or that cannot be loaded,
is discarded with a :class:`CacheWarning` and the run computed again. ``refresh=True``
(the studies' ``--no-cache``) runs the prototype anew and replaces the entry. A cache
that cannot be written is reported with a :class:`CacheWarning`; the run is still returned.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
import warnings
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

from studies.provenance import REPO_ROOT
from vehicle.maneuver import Maneuver
from vehicle.parameters import VehicleParameters
from vehicle.run import VehicleRun

#: where the studies cache the prototype's runs unless told otherwise (``--cache-dir``)
DEFAULT_CACHE = REPO_ROOT / ".cache" / "prototype"
#: version of the entry format, in the key file and in the key itself: 2 since the runs
#: carry their sensors (``VehicleRun.sensors``, issue 9), 3 since they carry the wheels'
#: spin axes (``VehicleRun.wheel_spin_axis``), so that an older entry is never returned
#: but recomputed
FORMAT = 3


class CacheWarning(UserWarning):
    """A cache entry was discarded, or the cache could not be written; the message says which."""


def cache_key(params_file: str | Path, maneuver_file: str | Path, dt: float, t_end: float | None) -> str:
    """Hash of everything the prototype run depends on: its input files, step, end time,
    the whole of ``vehicle/`` (loader, maneuver interpolation, tire law, prototype, the
    sensors) and the entry :data:`FORMAT`."""
    h = hashlib.sha256()
    h.update(f"format {FORMAT}\n".encode())
    code = sorted((Path(__file__).parents[1] / "vehicle").glob("*.py"))
    for path in (params_file, maneuver_file, *code):
        h.update(Path(path).read_bytes())
    h.update(repr((dt, t_end)).encode())
    return h.hexdigest()


def entry_paths(cache: Path, key: str) -> tuple[Path, Path, Path]:
    """The run, key and lock files of ``key`` in ``cache``."""
    stem = Path(cache) / f"prototype-{key[:16]}"
    return stem.with_suffix(".npz"), stem.with_suffix(".key"), stem.with_suffix(".lock")


@contextlib.contextmanager
def _exclusive(lock_file: Path) -> Iterator[None]:
    with open(lock_file, "a+b") as f:     # closing it releases the lock
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        yield


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_entry(run_file: Path, key_file: Path, key: str) -> VehicleRun | None:
    """The entry's run; None if there is none. A damaged entry warns and gives None."""
    if not run_file.exists() and not key_file.exists():
        return None
    if not key_file.is_file():
        warnings.warn(f"prototype cache: {run_file} has no key file {key_file.name}: discarded, running "
                      "the prototype again", CacheWarning, stacklevel=2)
        return None
    try:
        info = json.loads(key_file.read_text())
        stored_key, stored_sha = info["key"], info["npz_sha256"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        warnings.warn(f"prototype cache: key file {key_file} is unreadable ({exc!r}, perhaps of an older "
                      "version): entry discarded, running the prototype again", CacheWarning, stacklevel=2)
        return None
    if stored_key != key:   # another key with the same first 16 digits: not this run
        return None
    if not run_file.is_file():
        warnings.warn(f"prototype cache: {run_file} is missing beside its key file: running the prototype "
                      "again", CacheWarning, stacklevel=2)
        return None
    sha = _sha256(run_file)
    if sha != stored_sha:
        warnings.warn(f"prototype cache: {run_file} is corrupt or truncated (sha256 {sha[:12]}..., its key "
                      f"file says {str(stored_sha)[:12]}...): discarded, running the prototype again",
                      CacheWarning, stacklevel=2)
        return None
    try:
        return VehicleRun.load_npz(run_file)
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        warnings.warn(f"prototype cache: {run_file} cannot be loaded ({exc!r}): discarded, running the "
                      "prototype again", CacheWarning, stacklevel=2)
        return None


def load_entry(cache: Path, key: str) -> VehicleRun | None:
    """The cached run of ``key`` if intact (else None, with a :class:`CacheWarning` if damaged)."""
    run_file, key_file, lock_file = entry_paths(cache, key)
    if not Path(cache).is_dir():
        return None
    try:
        lock = open(lock_file, "a+b")
    except OSError:           # a read-only cache: read without the lock
        return _read_entry(run_file, key_file, key)
    with lock:                # closing it releases the lock
        fcntl.flock(lock.fileno(), fcntl.LOCK_SH)
        return _read_entry(run_file, key_file, key)


def _replace_atomically(write, dest: Path) -> None:
    """``write(file)`` into a temporary file beside ``dest``, flushed, then ``os.replace``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def store_entry(cache: Path, key: str, run: VehicleRun) -> None:
    """Write ``run`` as the entry of ``key``: both files atomically, under the key's lock.

    Raises
    ------
    OSError
        If the cache folder cannot be written.
    """
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    run_file, key_file, lock_file = entry_paths(cache, key)
    # the run is written (and hashed) before the lock is taken; only the moves are serialized
    fd, tmp = tempfile.mkstemp(prefix=f".{run_file.name}.", suffix=".tmp", dir=cache)
    try:
        with os.fdopen(fd, "wb") as f:
            run.save_npz(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        sha = _sha256(Path(tmp))
        info = (json.dumps({"key": key, "npz_sha256": sha, "format": FORMAT}, indent=1) + "\n").encode()
        with _exclusive(lock_file):
            os.replace(tmp, run_file)
            _replace_atomically(lambda f: f.write(info), key_file)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def simulate_prototype_run(params: VehicleParameters, maneuver: Maneuver, dt: float,
                           t_end: float | None) -> VehicleRun:
    """The Exudyn prototype's run (no cache); imported late, so that the cache needs no Exudyn."""
    from vehicle.prototype import Prototype

    return Prototype(params, maneuver, dt).simulate(t_end)


def prototype_run(params: VehicleParameters, maneuver: Maneuver, dt: float, t_end: float | None,
                  cache: Path | None, *, refresh: bool = False,
                  on_run: Callable[[], None] | None = None) -> tuple[VehicleRun, bool]:
    """The prototype's run on ``maneuver``, from ``cache`` when an intact entry matches.

    Parameters
    ----------
    params, maneuver
        The car and its inputs (their files, ``.source``, are part of the key).
    dt, t_end
        Step and end time of the run (``t_end`` None: the maneuver's).
    cache
        The cache folder; None: run the prototype and cache nothing.
    refresh
        Run the prototype even if an entry matches, and replace the entry (``--no-cache``).
    on_run
        Called just before the prototype runs (not when the run comes from the cache), e.g.
        :meth:`studies.kernel_warm_up.KernelWarmUp.start`.

    Returns
    -------
    run, cached
        The run, and whether it came from the cache.
    """
    if cache is not None:
        key = cache_key(params.source, maneuver.source, dt, t_end)
        if not refresh:
            run = load_entry(cache, key)
            if run is not None:
                return run, True
    if on_run is not None:
        on_run()
    run = simulate_prototype_run(params, maneuver, dt, t_end)
    if cache is None:
        return run, False
    try:
        store_entry(cache, key, run)
    except OSError as exc:
        warnings.warn(f"prototype cache: could not store the run in {cache}: {exc}", CacheWarning, stacklevel=2)
    return run, False
