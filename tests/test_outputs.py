"""The output folders of the studies: what they refuse, what they replace, what they leave alone."""

import importlib
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import studies.outputs as outputs
from studies.outputs import (
    MARKER,
    TEMP_MARKER,
    OutputError,
    check_output_folder,
    clean_stale_temporaries,
    study_output,
)
from studies.provenance import REPO_ROOT

STUDY, NAMES = "studies.example", ("a.txt", "b.txt", "summary.json")


def write(out: Path, files: dict[str, str], study: str = STUDY, names=NAMES) -> None:
    with study_output(out, study, names) as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)


def marker(out: Path) -> dict:
    return json.loads((out / MARKER).read_text())


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def fake_temporary(parent: Path, name: str, pid: int, age_s: float = 0.0) -> Path:
    folder = parent / name
    folder.mkdir()
    (folder / "summary.json").write_text("{}")
    (folder / TEMP_MARKER).write_text(json.dumps({
        "pid": pid, "host": socket.gethostname(), "created_unix": time.time() - age_s,
        "study": STUDY, "target": str(parent / "out")}))
    return folder


# ----------------------------------------------------------------------------- refused
@pytest.mark.parametrize("where, why", [
    (lambda: REPO_ROOT, "it is the repository root"),
    (lambda: REPO_ROOT.parent, "it is a parent of the repository root"),
    (lambda: Path("/"), "it is the filesystem root"),
])
def test_repository_root_its_parents_and_the_filesystem_root_are_refused(where, why):
    with pytest.raises(OutputError, match=why) as err:
        check_output_folder(where(), STUDY, NAMES)
    assert str(where()) in str(err.value)


def test_relative_path_to_the_repository_root_is_refused(monkeypatch):
    monkeypatch.chdir(REPO_ROOT / "studies")
    with pytest.raises(OutputError, match=r"--out '\.\.' \(.*\): it is the repository root"):
        check_output_folder(Path(".."), STUDY, NAMES)


def test_home_folder_and_its_parents_are_refused(tmp_path, monkeypatch):
    home = tmp_path / "users" / "me"
    home.mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    assert Path.home() == home
    with pytest.raises(OutputError, match="it is the home folder"):
        check_output_folder(home, STUDY, NAMES)
    with pytest.raises(OutputError, match="it is the home folder"):
        check_output_folder(Path("~"), STUDY, NAMES)
    with pytest.raises(OutputError, match="a parent of the home folder"):
        check_output_folder(tmp_path / "users", STUDY, NAMES)
    check_output_folder(home / "results", STUDY, NAMES)    # inside it is fine


def test_existing_file_is_refused_and_left_as_it_was(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        write(f, {"a.txt": "x"})
    assert f.read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_path_below_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(OutputError, match="is not a folder"):
        check_output_folder(tmp_path / "f" / "out", STUDY, NAMES)


def test_foreign_non_empty_folder_is_refused_and_left_as_it_was(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "a.txt").write_text("not the study's")
    with pytest.raises(OutputError, match=r"not empty \(a.txt\) and no study wrote it"):
        write(out, {"a.txt": "x"})
    assert (out / "a.txt").read_text() == "not the study's"
    assert [p.name for p in out.iterdir()] == ["a.txt"]


def test_folder_of_another_study_is_refused(tmp_path):
    out = tmp_path / "out"
    write(out, {"a.txt": "first"}, study="studies.other")
    with pytest.raises(OutputError, match="holds the results of studies.other, not of studies.example"):
        check_output_folder(out, STUDY, NAMES)
    with pytest.raises(OutputError, match="studies.other"):
        write(out, {"a.txt": "second"})
    assert (out / "a.txt").read_text() == "first"


def test_malformed_marker_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / MARKER).write_text("{not json")
    with pytest.raises(OutputError, match="marker .* cannot be read"):
        check_output_folder(out, STUDY, NAMES)
    (out / MARKER).write_text(json.dumps({"study": STUDY, "files": "a.txt"}))
    with pytest.raises(OutputError, match="not one that a study writes"):
        check_output_folder(out, STUDY, NAMES)


# ---------------------------------------------------------------------------- writing
def test_new_and_empty_folders_are_written_with_a_marker(tmp_path):
    out = tmp_path / "new" / "deeper"
    write(out, {"a.txt": "1", "summary.json": "{}"})
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "a.txt", "summary.json"])
    m = marker(out)
    assert m["study"] == STUDY and m["files"] == ["a.txt", "summary.json"]
    empty = tmp_path / "empty"
    empty.mkdir()
    write(empty, {"b.txt": "2"})
    assert marker(empty)["files"] == ["b.txt"]
    # nothing is left beside the targets
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "new"]
    assert [p.name for p in (tmp_path / "new").iterdir()] == ["deeper"]


def test_only_the_studys_own_files_are_replaced_or_removed(tmp_path):
    out = tmp_path / "out"
    write(out, {"a.txt": "old a", "b.txt": "old b"})
    (out / "notes.txt").write_text("the user's")
    write(out, {"a.txt": "new a"})
    assert (out / "a.txt").read_text() == "new a"
    assert not (out / "b.txt").exists()            # the study's, not written this time
    assert (out / "notes.txt").read_text() == "the user's"
    assert marker(out)["files"] == ["a.txt"]


def test_a_new_output_over_a_file_the_study_did_not_write_is_refused(tmp_path):
    out = tmp_path / "out"
    write(out, {"a.txt": "old a"})
    (out / "b.txt").write_text("the user's")
    with pytest.raises(OutputError, match="'b.txt' there was not written by studies.example"):
        write(out, {"a.txt": "new a", "b.txt": "new b"})
    assert (out / "b.txt").read_text() == "the user's"
    assert (out / "a.txt").read_text() == "old a"   # refused before anything moved
    assert marker(out)["files"] == ["a.txt"]


def test_an_undeclared_output_is_refused(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OutputError, match="'c.txt', which is not among its declared outputs"):
        write(out, {"a.txt": "x", "c.txt": "y"})
    assert not out.exists()


@pytest.mark.parametrize("error", [RuntimeError("plot failed"), KeyboardInterrupt()])
def test_a_failure_inside_the_block_leaves_the_old_results_intact(tmp_path, error):
    out = tmp_path / "out"
    write(out, {"a.txt": "old a", "b.txt": "old b"})
    before = {p.name: p.read_text() for p in out.iterdir()}
    with pytest.raises(type(error)):
        with study_output(out, STUDY, NAMES) as tmp:
            (tmp / "a.txt").write_text("new a")
            raise error
    assert {p.name: p.read_text() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]   # no temporary folder left


def test_the_target_is_checked_again_when_the_block_ends(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OutputError, match="no study wrote it"):
        with study_output(out, STUDY, NAMES) as tmp:
            (tmp / "a.txt").write_text("new")
            out.mkdir()
            (out / "other.txt").write_text("appeared during the run")
    assert [p.name for p in out.iterdir()] == ["other.txt"]


# ------------------------------------------------------------- adopting a default folder
def fake_repo(tmp_path: Path, monkeypatch) -> Path:
    repo = tmp_path / "repo"
    (repo / "results" / "example").mkdir(parents=True)
    monkeypatch.setattr(outputs, "REPO_ROOT", repo)
    return repo / "results" / "example"


def test_default_folder_with_only_the_studys_file_names_is_adopted(tmp_path, monkeypatch):
    default = fake_repo(tmp_path, monkeypatch)
    (default / "a.txt").write_text("committed a")
    (default / "b.txt").write_text("committed b")
    write(default, {"a.txt": "new a"})
    assert (default / "a.txt").read_text() == "new a"
    assert not (default / "b.txt").exists()
    assert marker(default)["files"] == ["a.txt"]


def test_default_folder_with_another_file_is_not_adopted(tmp_path, monkeypatch):
    default = fake_repo(tmp_path, monkeypatch)
    (default / "a.txt").write_text("committed a")
    (default / "notes.txt").write_text("the user's")
    with pytest.raises(OutputError, match="no study wrote it"):
        check_output_folder(default, STUDY, NAMES)
    # the same names elsewhere are not adopted either
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "a.txt").write_text("x")
    with pytest.raises(OutputError, match="no study wrote it"):
        check_output_folder(elsewhere, STUDY, NAMES)


# ----------------------------------------------------------- leftovers of crashed writes
def test_stale_temporary_folders_are_cleaned_at_the_next_write(tmp_path):
    dead = fake_temporary(tmp_path, ".study-tmp-out-dead", dead_pid())
    old = fake_temporary(tmp_path, ".study-tmp-out-old", os.getppid(), age_s=3 * 24 * 3600)
    live = fake_temporary(tmp_path, ".study-tmp-other-live", os.getppid())
    write(tmp_path / "out", {"a.txt": "x"})
    assert not dead.exists() and not old.exists()
    assert live.exists() and (live / "summary.json").exists()    # its writer is still running


def test_folders_without_the_temporary_marker_are_never_removed(tmp_path):
    unmarked = tmp_path / ".study-tmp-out-unmarked"
    unmarked.mkdir()
    (unmarked / "data.bin").write_text("someone's")
    old_style = tmp_path / ".out.abc123"          # what the former atomic_output left
    old_style.mkdir()
    (old_style / "summary.json").write_text("{}")
    dotted = tmp_path / ".config"
    dotted.mkdir()
    write(tmp_path / "out", {"a.txt": "x"})
    assert clean_stale_temporaries(tmp_path) == []
    assert (unmarked / "data.bin").read_text() == "someone's"
    assert (old_style / "summary.json").exists() and dotted.is_dir()


def test_a_write_killed_midway_is_cleaned_by_the_next(tmp_path):
    out = tmp_path / "out"
    write(out, {"a.txt": "old a"})
    code = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from studies.outputs import study_output
        with study_output(Path({str(out)!r}), {STUDY!r}, {NAMES!r}) as tmp:
            (tmp / "a.txt").write_text("new a")
            print(tmp, flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
    try:
        tmp = Path(proc.stdout.readline().strip())
        assert tmp.is_dir() and tmp.parent == tmp_path
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    assert tmp.is_dir()                                      # SIGKILL: nothing cleaned up
    assert (out / "a.txt").read_text() == "old a"
    write(out, {"a.txt": "newer a"})
    assert not tmp.exists()
    assert (out / "a.txt").read_text() == "newer a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# ----------------------------------------------------------------- through a real study
def test_study_refuses_a_bad_out_before_it_runs(tmp_path, monkeypatch, capsys):
    import studies.prototype as study

    def no_run(*args, **kwargs):
        raise AssertionError("the prototype must not run")

    monkeypatch.setattr(study, "Prototype", no_run)
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    for out, why in ((REPO_ROOT, "it is the repository root"), (notes, "it exists and is not a folder")):
        assert study.main(["--t-end", "0.05", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"studies.prototype: error: --out '{out}'" in err and why in err
    assert (REPO_ROOT / "pyproject.toml").is_file() and (REPO_ROOT / "studies").is_dir()
    assert notes.read_text() == "mine"


STUDIES = ("prototype", "passat_observer", "benchmark", "covariance_sweep", "cross_check", "filter_comparison")


@pytest.mark.parametrize("name", STUDIES)
def test_every_study_may_write_its_default_results_folder(name):
    """The committed ``results/<name>/`` holds only files the study declares (or its marker),
    and the study's default ``--out`` is that folder."""
    study = importlib.import_module(f"studies.{name}")
    assert study.DEFAULT_OUT == Path("results") / name
    assert outputs.default_folder(study.STUDY) == REPO_ROOT / "results" / name
    check_output_folder(REPO_ROOT / study.DEFAULT_OUT, study.STUDY, study.OUTPUTS)
