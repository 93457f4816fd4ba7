"""Reading a TOML input file, and checking its keys and numbers, with errors that name them.

Shared by the parameter file (:mod:`vehicle.parameters`) and the maneuver file
(:mod:`vehicle.maneuver`); each passes its own error class. Keys are named dotted from
the file's root (``chassis.mass_kg``), array elements by their index
(``chassis.com_m[0]``, ``rack_m.knots[3][1]``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Collection, Sequence
from difflib import get_close_matches
from pathlib import Path
from typing import Any

import numpy as np


def read_toml(path: Path, error: type[Exception], what: str) -> dict[str, Any]:
    """Parse ``path``; a missing or malformed file raises ``error`` naming it."""
    if not path.is_file():
        raise error(f"{what} file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from exc


def dotted(path: str, name: str) -> str:
    """The full name of key ``name`` of the table at ``path`` (``""``: the root)."""
    return f"{path}.{name}" if path else name


def check_keys(
    data: dict[str, Any],
    path: str,
    known: Sequence[str],
    error: type[Exception],
    required: Collection[str] = (),
) -> None:
    """Reject the keys of table ``data`` (at ``path``) that are not ``known``, then the missing ones.

    Unknown keys are checked first, so a misspelt key is reported by its own name even
    when the key it was meant to be is then missing. Each unknown key is given with its
    closest known key (``difflib.get_close_matches``; the missing ones are preferred).

    Parameters
    ----------
    data
        The table.
    path
        Its dotted name, ``""`` for the file's root.
    known
        Every key the table may have.
    error
        Exception class raised, with a message naming the keys.
    required
        The keys it must have.

    Raises
    ------
    error
        ``unknown key 'chassis.mas_kg' (did you mean 'chassis.mass_kg'?)``, or
        ``missing key 'chassis.mass_kg'``.
    """
    known_names = [str(k) for k in known]
    missing = [k for k in required if k not in data]
    unknown = [str(k) for k in data if k not in known_names]
    if unknown:
        parts = []
        for name in unknown:
            close = get_close_matches(name, missing, n=1) or get_close_matches(name, known_names, n=1)
            hint = f"did you mean '{dotted(path, close[0])}'?" if close else "wrong unit suffix or misspelt?"
            parts.append(f"'{dotted(path, name)}' ({hint})")
        plural = "s" if len(parts) > 1 else ""
        where = f"'{path}'" if path else "the file's top level"
        raise error(
            f"unknown key{plural} " + ", ".join(parts)
            + f"; the keys of {where} are: " + ", ".join(known_names)
        )
    if missing:
        names = ", ".join(f"'{dotted(path, k)}'" for k in missing)
        raise error(f"missing key{'s' if len(missing) > 1 else ''} {names}")


def number(value: Any, key: str, error: type[Exception]) -> float:
    """A finite int or float (not a bool, not a string) as a float.

    Raises
    ------
    error
        ``'chassis.com_m[0]' must be a number, got True``, or ``... must be finite``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"'{key}' must be a number, got {value!r}")
    result = float(value)
    if not math.isfinite(result):
        raise error(f"'{key}' must be finite, got {result!r}")
    return result


def numeric_array(
    value: Any,
    shape: tuple[int | None, ...],
    key: str,
    error: type[Exception],
    what: str | None = None,
) -> np.ndarray:
    """Nested arrays of numbers of the given shape, checked element by element, as floats.

    Unlike ``np.asarray(value, dtype=float)`` this converts no bool (``true`` is not 1)
    and no string (``"1.0"`` is not 1.0): every element must pass :func:`number`.

    Parameters
    ----------
    value
        Nested lists (or tuples, or a numpy array) from the file.
    shape
        Expected shape; ``None`` is any length of at least one.
    key
        Dotted name of the entry.
    error
        Exception class raised, with a message naming the entry or its element.
    what
        How the expected value is described in messages; default: its shape.

    Raises
    ------
    error
        ``'rear.lower_link_m' must be an array of shape (2, 3): 'rear.lower_link_m[1]'
        has 2 entries``, ``'chassis.com_m[0]' must be a number, got True``, ...
    """
    dims = ", ".join("n" if n is None else str(n) for n in shape)
    expected = what or f"an array of shape ({dims}{',' if len(shape) == 1 else ''})"

    def fail(label: str, top: str, nested: str) -> Exception:
        if label == key:
            return error(f"'{key}' must be {expected}, {top}")
        return error(f"'{key}' must be {expected}: '{label}' {nested}")

    def walk(node: Any, depth: int, label: str) -> Any:
        if depth == len(shape):
            return number(node, label, error)
        if isinstance(node, np.ndarray):
            node = node.tolist()
        if not isinstance(node, (list, tuple)):
            raise fail(label, f"got {node!r}", f"is {node!r}")
        n = shape[depth]
        if (n is None and not node) or (n is not None and len(node) != n):
            entries = f"{len(node)} {'entry' if len(node) == 1 else 'entries'}: {list(node)!r}"
            raise fail(label, f"got {entries}", f"has {entries}")
        return [walk(item, depth + 1, f"{label}[{i}]") for i, item in enumerate(node)]

    return np.array(walk(value, 0, key), dtype=float)
