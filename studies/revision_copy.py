"""A past revision's ``observer`` and ``vehicle`` packages, importable beside the work tree's.

To time two revisions in one process (:mod:`studies.paired_timing`), the base revision's
packages are taken from git (``git archive``) into a folder of their own and renamed
``observer_<sha7>`` and ``vehicle_<sha7>``: in their sources every ``import observer...``
and ``from vehicle...``, every string that names one of their modules (``"observer.x"``)
and every path to a package folder (``/ "vehicle"``) is rewritten
(:func:`rewrite_source`). Their numba kernels then compile into that folder's caches,
which a later run on the same commit reuses: the folder is kept under the system's
temporary folder, named by the full commit, and written whole before it is used.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from studies.provenance import REPO_ROOT

#: the packages a revision copy holds
PACKAGES = ("observer", "vehicle")
#: the file that says a revision copy is complete
COMPLETE = ".complete"


class RevisionError(ValueError):
    """A revision that git does not know, or a copy that cannot be made; the message names it."""


def resolve_revision(revision: str, repo: Path = REPO_ROOT) -> str:
    """The full commit of ``revision`` (a hash, a tag, ``HEAD~2``, ...) in ``repo``."""
    done = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{revision}^{{commit}}"], cwd=repo,
                          capture_output=True, text=True)
    if done.returncode != 0 or not done.stdout.strip():
        raise RevisionError(f"--base {revision!r}: not a commit of the repository at {repo}")
    return done.stdout.strip()


def package_names(commit: str) -> dict[str, str]:
    """The names of the copied packages: ``{"observer": "observer_<sha7>", ...}``."""
    return {name: f"{name}_{commit[:7]}" for name in PACKAGES}


def rewrite_source(text: str, names: dict[str, str]) -> str:
    """``text`` (a module's source) with the packages ``names`` renamed (module docstring)."""
    for old, new in names.items():
        text = re.sub(rf"\b(from|import)(\s+){old}\b", rf"\g<1>\g<2>{new}", text)
        text = re.sub(rf"([\"']){old}\.", rf"\g<1>{new}.", text)
        text = re.sub(rf"/\s*([\"']){old}\1", rf"/ \g<1>{new}\g<1>", text)
    return text


def revision_packages(commit: str, repo: Path = REPO_ROOT, root: Path | None = None) -> dict[str, str]:
    """Make the copy of ``commit`` (a full hash, :func:`resolve_revision`) importable.

    The copy goes to ``root`` (default ``<tmp>/observer-revisions``) as ``<root>/<commit>/``,
    made once; that folder is put first on ``sys.path``. Returns :func:`package_names`.

    Raises
    ------
    RevisionError
        If git cannot archive the packages of ``commit``.
    """
    names = package_names(commit)
    base = Path(tempfile.gettempdir()) / "observer-revisions" if root is None else Path(root)
    target = base / commit
    if not (target / COMPLETE).exists():
        _extract(commit, repo, base, target, names)
    if str(target) not in sys.path:
        sys.path.insert(0, str(target))
    return names


def _extract(commit: str, repo: Path, base: Path, target: Path, names: dict[str, str]) -> None:
    """Archive, rename and rewrite into a new folder, then move it to ``target`` in one rename."""
    done = subprocess.run(["git", "archive", "--format=tar", commit, *PACKAGES], cwd=repo, capture_output=True)
    if done.returncode != 0:
        raise RevisionError(f"git archive of {commit[:12]} failed: {done.stderr.decode(errors='replace').strip()}")
    base.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{commit[:7]}-", dir=base))
    try:
        with tarfile.open(fileobj=io.BytesIO(done.stdout)) as archive:
            archive.extractall(work, filter="data")
        for old, new in names.items():
            (work / old).rename(work / new)
            for path in (work / new).rglob("*.py"):
                path.write_text(rewrite_source(path.read_text(encoding="utf-8"), names), encoding="utf-8")
        (work / COMPLETE).write_text(commit + "\n", encoding="utf-8")
        try:
            os.replace(work, target)
        except OSError:
            if not (target / COMPLETE).exists():     # not another run's complete copy
                raise
    finally:
        if work.exists():
            shutil.rmtree(work)
