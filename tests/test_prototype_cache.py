"""The prototype-run cache: intact entries reused, damaged ones discarded, writers safe together."""

import hashlib
import json
import multiprocessing
import threading
from types import SimpleNamespace

import numpy as np
import pytest

import studies.prototype_cache as pc
from studies.prototype_cache import CacheWarning, cache_key, entry_paths, load_entry, prototype_run, store_entry
from vehicle.maneuver import DEFAULT_MANEUVER_FILE
from vehicle.parameters import DEFAULT_PARAMETER_FILE
from vehicle.run import VehicleRun

PARAMS = SimpleNamespace(source=str(DEFAULT_PARAMETER_FILE))
MANEUVER = SimpleNamespace(source=str(DEFAULT_MANEUVER_FILE))
DT, T_END = 1e-3, 0.002


def tiny_run(tag: float, samples: int = 3) -> VehicleRun:
    """A run of ``samples`` samples whose channels all equal ``tag`` (no Exudyn)."""
    z3, z43 = np.zeros((samples, 3)), np.zeros((samples, 4, 3))
    return VehicleRun(
        time=np.arange(samples) * DT, channels=np.full((samples, 14), float(tag)), com=z3, cardan=z3,
        chassis_rotation=np.tile(np.eye(3), (samples, 1, 1)), com_velocity=z3, com_acceleration=z3,
        chassis_angular_velocity=z3, tire_force=z43, wheel_angular_velocity=z43, rack=np.zeros(samples),
        rack_input=np.zeros(samples), torque_input=np.zeros(samples), dt=DT, steps=samples - 1,
        cpu_time_s=float(tag), wall_time_s=float(tag), newton_iterations=samples, jacobian_evaluations=1,
    )


@pytest.fixture
def runs(monkeypatch):
    """The prototype replaced by :func:`tiny_run`; the list of the tags it has produced."""
    made: list[int] = []

    def fake(params, maneuver, dt, t_end):
        made.append(len(made) + 1)
        return tiny_run(made[-1])

    monkeypatch.setattr(pc, "simulate_prototype_run", fake)
    return made


def key() -> str:
    return cache_key(PARAMS.source, MANEUVER.source, DT, T_END)


def tag_of(run: VehicleRun) -> float:
    return float(run.channels[0, 0])


def entry_is_valid(cache) -> bool:
    run_file, key_file, _ = entry_paths(cache, key())
    info = json.loads(key_file.read_text())
    return info["key"] == key() and info["npz_sha256"] == hashlib.sha256(run_file.read_bytes()).hexdigest()


def test_a_stored_run_is_reused(tmp_path, runs):
    cache = tmp_path / "cache"
    first, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, cache)
    assert not cached and runs == [1] and entry_is_valid(cache)
    again, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, cache)
    assert cached and runs == [1]
    np.testing.assert_array_equal(again.channels, first.channels)
    assert again.cpu_time_s == first.cpu_time_s
    # only the entry and its lock: no temporary files left
    assert sorted(p.suffix for p in cache.iterdir()) == [".key", ".lock", ".npz"]
    # another step is another entry
    _, cached = prototype_run(PARAMS, MANEUVER, 2 * DT, T_END, cache)
    assert not cached and runs == [1, 2]


def test_on_run_is_called_only_when_the_prototype_runs(tmp_path, runs):
    cache, calls = tmp_path / "cache", []
    prototype_run(PARAMS, MANEUVER, DT, T_END, cache, on_run=lambda: calls.append(len(runs)))
    assert calls == [0] and runs == [1]          # before the run
    _, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, cache, on_run=lambda: calls.append(len(runs)))
    assert cached and calls == [0]
    prototype_run(PARAMS, MANEUVER, DT, T_END, None, on_run=lambda: calls.append(len(runs)))
    assert calls == [0, 1]


def test_no_cache_folder_runs_and_stores_nothing(tmp_path, runs):
    run, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, None)
    assert not cached and tag_of(run) == 1 and list(tmp_path.iterdir()) == []


def damage_truncated(cache):
    run_file = entry_paths(cache, key())[0]
    run_file.write_bytes(run_file.read_bytes()[: run_file.stat().st_size // 2])


def damage_checksum(cache):
    key_file = entry_paths(cache, key())[1]
    info = json.loads(key_file.read_text())
    info["npz_sha256"] = "0" * 64
    key_file.write_text(json.dumps(info))


def damage_key_file(cache):
    entry_paths(cache, key())[1].unlink()


def damage_old_format(cache):
    entry_paths(cache, key())[1].write_text(key())     # the former plain-text key, no checksum


@pytest.mark.parametrize("damage, message", [
    (damage_truncated, "corrupt or truncated"),
    (damage_checksum, "corrupt or truncated"),
    (damage_key_file, "has no key file"),
    (damage_old_format, "is unreadable"),
])
def test_a_damaged_entry_is_discarded_with_a_warning_and_repaired(tmp_path, runs, damage, message):
    cache = tmp_path / "cache"
    prototype_run(PARAMS, MANEUVER, DT, T_END, cache)
    damage(cache)
    with pytest.warns(CacheWarning, match=message):
        run, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, cache)
    assert not cached and tag_of(run) == 2 and runs == [1, 2]
    assert entry_is_valid(cache)
    run, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, cache)
    assert cached and tag_of(run) == 2


def test_refresh_runs_anew_and_replaces_even_a_broken_entry(tmp_path, runs, recwarn):
    cache = tmp_path / "cache"
    prototype_run(PARAMS, MANEUVER, DT, T_END, cache)
    run, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, cache, refresh=True)
    assert not cached and tag_of(run) == 2
    damage_truncated(cache)
    run, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, cache, refresh=True)
    assert not cached and tag_of(run) == 3 and entry_is_valid(cache)
    assert not [w for w in recwarn if issubclass(w.category, CacheWarning)]   # refresh does not read
    run, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, cache)
    assert cached and tag_of(run) == 3


def test_a_cache_that_cannot_be_written_warns_and_still_returns_the_run(tmp_path, runs):
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("")
    with pytest.warns(CacheWarning, match="could not store the run"):
        run, cached = prototype_run(PARAMS, MANEUVER, DT, T_END, not_a_folder)
    assert not cached and tag_of(run) == 1


@pytest.mark.filterwarnings("error::studies.prototype_cache.CacheWarning")
def test_concurrent_writers_and_readers_of_one_key_threads(tmp_path):
    cache, k = tmp_path / "cache", key()
    candidates = {tag: tiny_run(tag, samples=400) for tag in (1, 2, 3)}
    failures: list[BaseException] = []
    seen: set[float] = set()
    done = threading.Event()

    def writer(tag):
        try:
            for _ in range(15):
                store_entry(cache, k, candidates[tag])
        except BaseException as exc:   # noqa: BLE001 - reported by the test below
            failures.append(exc)

    def reader():
        try:
            while not done.is_set():
                run = load_entry(cache, k)
                if run is not None:
                    seen.add(tag_of(run))
                    np.testing.assert_array_equal(run.channels, candidates[tag_of(run)].channels)
        except BaseException as exc:   # noqa: BLE001
            failures.append(exc)

    writers = [threading.Thread(target=writer, args=(tag,)) for tag in candidates]
    readers = [threading.Thread(target=reader) for _ in range(2)]
    for t in readers + writers:
        t.start()
    for t in writers:
        t.join()
    done.set()
    for t in readers:
        t.join()
    assert failures == []
    assert seen and seen <= set(candidates)
    assert entry_is_valid(cache) and tag_of(load_entry(cache, k)) in candidates
    assert sorted(p.suffix for p in cache.iterdir()) == [".key", ".lock", ".npz"]


def _compute_and_check(cache, tag: int, rounds: int, errors) -> None:
    """One process: compute the same key as the others, store it, read it back, repeatedly."""
    import warnings

    warnings.simplefilter("error", CacheWarning)
    try:
        for _ in range(rounds):
            store_entry(cache, key(), tiny_run(tag, samples=400))
            run = load_entry(cache, key())
            assert run is not None and tag_of(run) in (1, 2)
    except BaseException as exc:    # noqa: BLE001 - sent back to the test
        errors.put(repr(exc))


def test_two_processes_computing_the_same_key_both_end_with_a_valid_entry(tmp_path):
    ctx = multiprocessing.get_context("fork")
    errors = ctx.Queue()
    cache = tmp_path / "cache"
    procs = [ctx.Process(target=_compute_and_check, args=(cache, tag, 20, errors)) for tag in (1, 2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=60)
    assert [p.exitcode for p in procs] == [0, 0]
    assert errors.empty()
    assert entry_is_valid(cache) and tag_of(load_entry(cache, key())) in (1, 2)
