"""The plant clock a client estimates from the stamps of arriving measurements
(core.execution.plant_clock): never behind the plant (a program stamped from it would be stale),
close to it in real time and on simulated time, whatever the delivery delays."""

import numpy as np
import pytest

from elbow_motor_program.core.execution.plant_clock import PlantClock

MS = 1_000_000  # ns


def arrivals(rate, seconds, delays, period=0.005, origin=10**18):
    """(local ns, stamp ns, true plant clock at local) for a plant at ``rate`` publishing every
    ``period`` [s] of local time, each message delivered ``delays[k]`` [s] late."""
    for k in range(int(seconds / period)):
        sent = k * period
        local = origin + int((sent + delays[k]) * 1e9)
        yield local, origin + int(rate * sent * 1e9), origin + int(rate * (sent + delays[k]) * 1e9)


@pytest.mark.parametrize("rate", [1.0, 0.4, 0.2, 2.0])
def test_the_estimate_follows_the_plant_and_is_never_behind_it(rate):
    """Delivery delays of a loaded machine: 0.5 ms at least, exponential (mean 4 ms), and a
    stretch of 0.3 s delivered 150 ms late (a starved executor)."""
    rng = np.random.default_rng(3)
    delays = 0.0005 + rng.exponential(0.004, 1000)
    delays[300:360] += 0.15
    clock = PlantClock()
    errors = []
    for local, stamp, _ in arrivals(rate, 5.0, delays):
        clock.observe(local, stamp)
        probe = local + 3 * MS  # a program stamped between two arrivals
        truth = 10**18 + rate * (probe - 10**18)
        errors.append((clock.now(probe) - truth) / MS)
    errors = np.array(errors)
    settled = errors[240:]  # from 1.2 s on: the rate is measured (after 1 s)
    # a plant faster than real time: taken to run in real time until its rate is measured
    errors = errors if rate <= 1.0 else settled
    # behind by at most the fastest delivery in real time; on simulated time by what a rate
    # measured to 0.3 % makes of the extrapolation (a fifth of the plant's max_start_delay)
    assert errors.min() > (-1.0 if rate == 1.0 else -10.0), "behind: its programs would be stale"
    # close: within 10 ms of local time (a program's start delayed by at most that)
    assert np.percentile(np.abs(settled), 99) < 10.0 * max(rate, 1.0)
    assert clock.rate == pytest.approx(rate, rel=0.01)
    assert clock.real_time == (rate == 1.0)


def test_before_a_rate_is_measured_the_estimate_is_ahead_of_a_slow_plant():
    clock = PlantClock()
    origin = 10**18
    for k in range(60):  # 0.3 s of a plant at 0.4 x real time
        clock.observe(origin + k * 5 * MS, origin + int(0.4 * k * 5 * MS))
    assert clock.rate == 1.0
    assert clock.now(origin + 300 * MS) >= origin + int(0.4 * 300 * MS)


def test_no_arrival_no_estimate():
    clock = PlantClock()
    assert clock.now(123) is None and clock.rate == 1.0 and not clock.known
