"""The folder a study writes its results into, and how it writes them.

A study writes only into a folder it owns, and replaces only its own files there:

* :func:`check_output_folder`, called at the start of every study's ``run_study``, before
  the long computation, refuses an ``--out`` that the study may not write (an
  :class:`OutputError`, exit code 2): the filesystem root, the user's home folder or a
  parent of it, the repository root (:data:`studies.provenance.REPO_ROOT`) or a parent
  of it, an existing path that is not a folder, a folder written by another study, and a
  non-empty folder that no study wrote.
* :func:`study_output` yields a new temporary folder next to the target; when the block
  succeeds, it checks the target again, moves the new files in one by one
  (``os.replace``), removes the files that the study wrote last time and not this time,
  and records what it wrote in the target's marker file, :data:`MARKER`. A block that
  fails leaves the previous results as they were.

The marker (JSON: ``study``, ``files``, ``written_utc``) is what makes a folder a study's.
Files that the study did not write are never removed nor overwritten: a new output with
the name of a file the marker does not list is refused.

A study may *adopt* its default folder ``results/<name>/`` of the repository (the
``results/`` folders committed before markers existed have none) when every entry there
is a file whose name is one of the study's declared outputs: those files become the
study's. Any other unmarked folder must be empty.

The temporary folders (``.study-tmp-<target>-*``) carry a marker of their own,
:data:`TEMP_MARKER`, with the writing process's id, host and start time. One left behind
by a crashed or killed write is removed by the next write into the same parent folder
when its process is dead (same host) or it is older than :data:`STALE_TEMP_AGE_S`;
nothing without that marker is ever removed.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Collection, Iterator
from pathlib import Path

from studies.provenance import REPO_ROOT

#: the file that says which study wrote a folder, and which files
MARKER = ".study-output.json"
#: the file that marks a temporary folder of :func:`study_output`
TEMP_MARKER = ".study-output-temp.json"
#: name prefix of the temporary folders
TEMP_PREFIX = ".study-tmp-"
#: a temporary folder this old is stale whatever its process (s)
STALE_TEMP_AGE_S = 24 * 3600.0


class OutputError(ValueError):
    """An output folder that the study may not write; the message names it and says why."""


def _refuse(out: Path, why: str) -> OutputError:
    shown = repr(str(out))
    resolved = Path(out).expanduser().absolute().resolve()
    if str(resolved) != str(out):
        shown += f" ({resolved})"
    return OutputError(f"--out {shown}: {why}; choose a new or empty folder, or one this study wrote")


def default_folder(study: str) -> Path:
    """The folder ``results/<name>/`` of the repository that ``study`` may adopt.

    ``studies.prototype`` -> ``<repository>/results/prototype``.
    """
    return REPO_ROOT / "results" / study.rsplit(".", 1)[-1]


def read_marker(folder: Path) -> dict | None:
    """The marker of ``folder`` (None: it has none); a malformed one raises :class:`OutputError`."""
    path = Path(folder) / MARKER
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _refuse(folder, f"its marker {MARKER} cannot be read ({exc})") from exc
    if (not isinstance(data, dict) or not isinstance(data.get("study"), str)
            or not isinstance(data.get("files"), list) or not all(isinstance(f, str) for f in data["files"])):
        raise _refuse(folder, f"its marker {MARKER} is not one that a study writes")
    return data


def _home() -> Path | None:
    try:
        return Path.home().resolve()
    except (RuntimeError, KeyError):   # no HOME and no password entry
        return None


def _forbidden(target: Path) -> str | None:
    """Why ``target`` (resolved) may never be an output folder; None if it may."""
    if target == Path(target.anchor):
        return "it is the filesystem root"
    home = _home()
    if home is not None and (target == home or target in home.parents):
        return "it is the home folder" if target == home else f"it is a parent of the home folder {home}"
    repo = REPO_ROOT.resolve()
    if target == repo:
        return "it is the repository root"
    if target in repo.parents:
        return f"it is a parent of the repository root {repo}"
    return None


def check_output_folder(out: Path, study: str, names: Collection[str]) -> Path:
    """Refuse an output folder that ``study`` may not write; returns it resolved.

    Call it at the start of ``run_study``, before the long computation;
    :func:`study_output` calls it again before it moves anything.

    Parameters
    ----------
    out
        The ``--out`` folder (need not exist).
    study
        The study's module name, e.g. ``"studies.prototype"``; recorded in the marker.
    names
        The file names the study may write there (for the adoption of its default folder).

    Raises
    ------
    OutputError
        Naming the folder and why (see the module docstring).
    """
    if isinstance(names, str):
        raise TypeError(f"names must be a collection of file names, not the string {names!r}")
    target = Path(out).expanduser().absolute().resolve()
    why = _forbidden(target)
    if why is not None:
        raise _refuse(Path(out), why)
    if target.exists():
        if not target.is_dir():
            raise _refuse(Path(out), "it exists and is not a folder")
        marker = read_marker(target)
        if marker is not None:
            if marker["study"] != study:
                raise _refuse(Path(out), f"it holds the results of {marker['study']}, not of {study}")
        else:
            entries = sorted(p.name for p in target.iterdir())
            adoptable = target == default_folder(study).resolve() and all(
                (target / name).is_file() and not (target / name).is_symlink() and name in names for name in entries)
            if entries and not adoptable:
                shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
                raise _refuse(Path(out), f"it is not empty ({shown}) and no study wrote it (no {MARKER})")
    ancestor = target.parent      # where the temporary folder goes (created if need be)
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise _refuse(Path(out), f"{ancestor} is not a folder")
    for folder in {ancestor, target if target.is_dir() else ancestor}:
        if not os.access(folder, os.W_OK | os.X_OK):
            raise _refuse(Path(out), f"{folder} is not writable")
    return target


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:     # another user's process
        return True
    except OSError:
        return False
    return True


def _is_stale(folder: Path, now: float) -> bool:
    """A temporary folder of :func:`study_output` whose write has died."""
    try:
        info = json.loads((folder / TEMP_MARKER).read_text())
        pid, host, created = int(info["pid"]), str(info["host"]), float(info["created_unix"])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        return False             # not (or not surely) ours: leave it
    if now - created > STALE_TEMP_AGE_S:
        return True
    return host == socket.gethostname() and pid != os.getpid() and not _pid_alive(pid)


def clean_stale_temporaries(parent: Path) -> list[Path]:
    """Remove the dead temporary folders of :func:`study_output` in ``parent``; returns them.

    Only folders named ``.study-tmp-*`` that hold :data:`TEMP_MARKER` are considered.
    """
    removed = []
    now = time.time()
    for entry in sorted(Path(parent).glob(TEMP_PREFIX + "*")):
        if entry.is_dir() and not entry.is_symlink() and (entry / TEMP_MARKER).is_file() and _is_stale(entry, now):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def _write_marker(folder: Path, study: str, files: Collection[str]) -> None:
    """The marker, atomically: a temporary file in ``folder``, then ``os.replace``."""
    data = {"study": study, "files": sorted(files),
            "written_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    fd, tmp = tempfile.mkstemp(prefix=MARKER + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(data, indent=2) + "\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, folder / MARKER)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _written_files(tmp: Path, out: Path, names: Collection[str]) -> list[str]:
    written = []
    for p in sorted(tmp.iterdir()):
        if p.name == TEMP_MARKER:
            continue
        if p.name == MARKER or not p.is_file() or p.is_symlink():
            raise _refuse(out, f"the study wrote {p.name!r}, which is not a plain file it may write")
        if p.name not in names:
            raise _refuse(out, f"the study wrote {p.name!r}, which is not among its declared outputs {sorted(names)}")
        written.append(p.name)
    return written


def _move_in(tmp: Path, target: Path, out: Path, study: str, names: Collection[str]) -> None:
    written = _written_files(tmp, out, names)
    target = check_output_folder(out, study, names)     # it may have changed during the run
    marker = read_marker(target) if target.is_dir() else None
    if marker is not None:
        owned = set(marker["files"])
    elif target.is_dir():   # adopted (check_output_folder allowed it): its files are the study's
        owned = {p.name for p in target.iterdir()}
    else:
        owned = set()
    for name in written:
        dest = target / name
        if (dest.exists() or dest.is_symlink()) and (name not in owned or not dest.is_file() or dest.is_symlink()):
            raise _refuse(out, f"{name!r} there was not written by {study}; it would be overwritten")
    target.mkdir(parents=True, exist_ok=True)
    # first list everything the folder may hold of ours, so that a crash while moving
    # leaves a marker that covers every file written so far
    _write_marker(target, study, owned | set(written))
    for name in written:
        os.replace(tmp / name, target / name)
    for name in sorted(owned - set(written)):
        old = target / name
        if old.is_file() and not old.is_symlink():
            old.unlink()
    _write_marker(target, study, written)


@contextlib.contextmanager
def study_output(out: Path, study: str, names: Collection[str]) -> Iterator[Path]:
    """Yield a temporary folder; when the block succeeds, its files become ``out``'s.

    Parameters
    ----------
    out
        The output folder, as :func:`check_output_folder` accepts it.
    study
        The study's module name (``"studies.prototype"``).
    names
        The file names the study may write; writing another one is refused.

    The block writes plain files into the yielded folder. Afterwards (see the module
    docstring) the folder is checked again, the files are moved in with ``os.replace``,
    the study's files of the previous run that were not written again are removed, and
    the marker is updated. If the block raises (any exception, Ctrl-C included), the
    temporary folder is removed and ``out`` is left untouched.

    Raises
    ------
    OutputError
        As :func:`check_output_folder`; or a new file would overwrite one that the study
        did not write; or the block wrote a file that is not among ``names``.
    """
    target = check_output_folder(out, study, names)
    parent = target.parent
    parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temporaries(parent)
    tmp = Path(tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{target.name}-", dir=parent))
    try:
        (tmp / TEMP_MARKER).write_text(json.dumps({
            "pid": os.getpid(), "host": socket.gethostname(), "created_unix": time.time(),
            "study": study, "target": str(target)}) + "\n")
        yield tmp
        _move_in(tmp, target, Path(out), study, names)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
