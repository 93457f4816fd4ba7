"""``studies.paired_timing``: a revision's packages copied beside the work tree's, and the
paired runs that time them against it.

The source rewriting is checked on the forms the packages use; the end-to-end run against
HEAD (whose estimates must then equal the work tree's to the bit) compiles a second copy of
every kernel, some minutes, and is marked slow.
"""

from __future__ import annotations

import json

import pytest

from studies import paired_timing
from studies.revision_copy import RevisionError, package_names, resolve_revision, rewrite_source

NAMES = {"observer": "observer_abc1234", "vehicle": "vehicle_abc1234"}


def test_rewrite_renames_imports_module_strings_and_package_paths():
    source = (
        "import observer.kernel_cache  # noqa\n"
        "from observer.natural.compiled import kinematic_kernels as kk\n"
        "from vehicle.parameters import load_parameters\n"
        "import vehicle\n"
        "spec = 'observer.car.model'\n"
        '_VEHICLE = _OBSERVER.parent / "vehicle"\n'
    )
    assert rewrite_source(source, NAMES) == (
        "import observer_abc1234.kernel_cache  # noqa\n"
        "from observer_abc1234.natural.compiled import kinematic_kernels as kk\n"
        "from vehicle_abc1234.parameters import load_parameters\n"
        "import vehicle_abc1234\n"
        "spec = 'observer_abc1234.car.model'\n"
        '_VEHICLE = _OBSERVER.parent / "vehicle_abc1234"\n'
    )


def test_rewrite_leaves_other_names_alone():
    source = "from observers import x\nself.observer = observer_run\nvehicle_run = 'vehicles.x'\n"
    assert rewrite_source(source, NAMES) == source


def test_revisions_resolve_to_commits_and_a_bad_one_is_named():
    head = resolve_revision("HEAD")
    assert len(head) == 40 and package_names(head)["observer"] == f"observer_{head[:7]}"
    with pytest.raises(RevisionError, match="'no-such-revision'"):
        resolve_revision("no-such-revision")


def test_a_bad_base_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert paired_timing.main(["--base", "no-such-revision", "--out", str(out), "--runs", "paper"]) == 2
    assert "no-such-revision" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow
def test_head_against_the_work_tree_is_the_same_to_the_bit(tmp_path):
    """At a clean work tree HEAD is the same code: every run's estimates and counters agree."""
    out = tmp_path / "out"
    assert paired_timing.main(["--base", "HEAD", "--t-end", "0.05", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["runs"]) == set(paired_timing.RUNS)
    for run in summary["runs"].values():
        assert run["max_state_difference"] == 0.0 and run["max_covariance_difference"] == 0.0
        assert run["counters_equal"] and run["updates"] > 0
        assert run["base"]["cpu_time_s"] > 0.0 and run["new"]["cpu_time_s"] > 0.0
