"""Edits of parsed TOML tables for the loader tests."""

import copy


def renamed(data: dict, path: str, new: str) -> dict:
    """A copy of ``data`` with the key at dotted ``path`` renamed to ``new`` (its value kept)."""
    data = copy.deepcopy(data)
    *parents, leaf = path.split(".")
    node = data
    for key in parents:
        node = node[key]
    node[new] = node.pop(leaf)
    return data
