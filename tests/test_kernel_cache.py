"""The compiled kernels' disk cache: one stamp over every kernel source (observer/kernel_cache.py).

numba alone checks a cached function against its own file; a kernel compiled with the
code of another file would then survive an edit of that file. These tests hold that every
module with cached kernels is covered, that the kernels use the project's locators, and
that an edit of any covered file changes the stamp.
"""

from __future__ import annotations

from pathlib import Path

import observer.kernel_cache as kc
from observer.natural.compiled import kinematic_kernels
from observer.car import tire_kernel

ROOT = Path(__file__).resolve().parents[1]


def test_every_module_with_cached_kernels_is_a_kernel_source():
    files = set(kc.kernel_files())
    for package in ("observer", "vehicle"):   # (studies/compiler_spike.py caches into its own temporary folders)
        for path in (ROOT / package).rglob("*.py"):
            if "cache=True" in path.read_text():
                assert path.resolve() in files, f"{path} has cached kernels but is not in KERNEL_SOURCES"
    # compiled from sources without cached kernels of their own: the tire law into
    # tire_kernel, the Newton stopping rule and the prediction into step_kernel
    assert (ROOT / "vehicle" / "tire.py").resolve() in files
    assert (ROOT / "observer" / "natural" / "newton_rule.py").resolve() in files
    assert (ROOT / "observer" / "natural" / "step_prediction.py").resolve() in files


def test_kernels_use_the_project_stamp():
    for dispatcher in (kinematic_kernels.solve_position, tire_kernel.tire_kernel):
        locator = dispatcher._cache._impl._locator
        assert isinstance(locator, kc.LOCATORS), type(locator)
        assert locator.get_source_stamp() == kc.kernel_source_hash()


def test_an_edit_of_any_kernel_source_changes_the_stamp(tmp_path, monkeypatch):
    copies = []
    for path in kc.kernel_files():
        copy = tmp_path / path.name
        copy.write_bytes(path.read_bytes())
        copies.append(copy)
    monkeypatch.setattr(kc, "KERNEL_SOURCES", tuple(copies))
    before = kc.kernel_source_hash()
    assert kc.kernel_source_hash() == before
    for copy in copies:
        text = copy.read_bytes()
        copy.write_bytes(text + b"\n# edited\n")
        assert kc.kernel_source_hash() != before, copy.name
        copy.write_bytes(text)
        assert kc.kernel_source_hash() == before
