"""The benchmark's noisy paper channels: the filter's own noise level, seeded, nothing else changed."""

import numpy as np

from observer.car.covariances import ObserverCovariances
from studies.benchmark import noisy_paper_channels
from vehicle.run import VehicleRun


def _run(steps: int) -> VehicleRun:
    """A run of smooth channels (the other records zero: the function reads only the channels)."""
    n = steps + 1
    t = 1e-3 * np.arange(n)
    z3, z43 = np.zeros((n, 3)), np.zeros((n, 4, 3))
    return VehicleRun(time=t, channels=np.outer(np.sin(t), np.arange(1.0, 15.0)), com=z3, cardan=z3,
                      chassis_rotation=np.zeros((n, 3, 3)), com_velocity=z3, com_acceleration=z3,
                      chassis_angular_velocity=z3, tire_force=z43, wheel_angular_velocity=z43, rack=np.zeros(n),
                      rack_input=np.zeros(n), torque_input=np.zeros(n), dt=1e-3, steps=steps, cpu_time_s=0.0,
                      wall_time_s=0.0, newton_iterations=0, jacobian_evaluations=0)


def test_noise_has_the_standard_deviations_the_filter_assumes_and_comes_from_the_seed():
    run = _run(20000)
    a, b, c = noisy_paper_channels(run, 7), noisy_paper_channels(run, 7), noisy_paper_channels(run, 8)
    np.testing.assert_array_equal(a.channels, b.channels)
    assert not np.array_equal(a.channels, c.channels)
    noise = a.channels - run.channels
    std = np.asarray(ObserverCovariances().sensor_std)
    np.testing.assert_allclose(noise.std(axis=0), std, rtol=0.03)       # 20001 samples: about 0.5 % per channel
    assert np.all(np.abs(noise.mean(axis=0)) < 0.03 * std)
    np.testing.assert_array_equal(a.time, run.time)
    assert a.channel_names == run.channel_names
