"""What every study writes beside its results.

* :func:`provenance`: the command that reproduces the results, the git revision (with a
  ``-dirty`` mark when the work tree has uncommitted changes), the date and the machine.
* :func:`write_json`: a results file in JSON, without NaN or Inf.

How and where the results are written (a folder the study owns, files replaced one by
one): :mod:`studies.outputs`.
"""

from __future__ import annotations

import datetime as _dt
import json
import platform
import shlex
import subprocess
import sys
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]


def git_revision() -> str:
    """Commit of the code, ``-dirty`` if tracked code differs from it; ``unknown`` outside a checkout."""
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        # results/ is what studies write: its state says nothing about the code
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results"],
            cwd=REPO_ROOT, capture_output=True, text=True, check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("-dirty" if dirty else "")


def provenance(module: str, argv: list[str] | None) -> dict[str, Any]:
    """Command, revision, date and machine of this run."""
    args = sys.argv[1:] if argv is None else argv
    return {
        "command": " ".join(["python", "-m", module, *map(shlex.quote, args)]),
        "git_revision": git_revision(),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
    }


def to_jsonable(value: Any) -> Any:
    """Dataclasses, tuples, paths and numpy scalars into JSON-ready values."""
    if is_dataclass(value) and not isinstance(value, type):
        return to_jsonable(asdict(value))
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item") and callable(value.item):
        return value.item()
    return value


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Pretty JSON; refuses NaN and Inf so that they never reach a results file."""
    path.write_text(json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n")

