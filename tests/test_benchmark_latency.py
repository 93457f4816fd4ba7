"""The benchmark's account of its largest updates (studies.benchmark.largest_updates)."""

import numpy as np
import pytest

from studies.benchmark import largest_updates


def test_the_largest_updates_come_largest_first_with_their_instant_and_iterations():
    latency = np.array([0.2, 1.5, 0.3, 0.9, 1.5]) * 1e-3
    times = np.arange(1, 6) * 1e-3
    iterations = np.array([1, 9, 2, 4, 3])
    out = largest_updates(latency, times, iterations, notes=((0.002, "substeps"), (0.003, "other")), count=3)
    assert [u["t_s"] for u in out] == pytest.approx([0.005, 0.002, 0.004])    # a tie: the later first
    assert [u["latency_s"] for u in out] == pytest.approx([1.5e-3, 1.5e-3, 0.9e-3])
    assert [u["newton_iterations"] for u in out] == [3, 9, 4]
    assert all(isinstance(u["newton_iterations"], int) for u in out)
    assert [u["notes"] for u in out] == [[], ["substeps"], []]
    assert len(largest_updates(latency, times, iterations, count=10)) == latency.size


def test_arrays_of_other_lengths_are_refused_with_their_shapes():
    with pytest.raises(ValueError, match=r"latency \(3,\), times \(2,\)"):
        largest_updates(np.zeros(3), np.zeros(2), np.zeros(3, dtype=int))
