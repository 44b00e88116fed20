"""What a world sensor's fault costs the blade (issue 20): a GNSS fix lost for 1 s with its
float solution 0.3 m off, and the laser's beam blocked for 2 s, each against the same run
without the fault (same seed, so every other noise is the same sample for sample). The edge
may move by at most 2 mm beyond the run without the fault.

The trench with the `sensing` study's settings (delays compensated, the IMU's pitch offset, the
load observer) and the nominal model; the faults fall while the body descends into the trench
(3.5-5.5 s), when the world sensor is needed most.

Both are known limits (strict xfails: they pass while the edge moves by more than 2 mm): without
its world sensor the filter carries the body's elevation on the chassis IMU's vertical
acceleration alone, and the elevation's error then grows with the rate's error learned from the
world sensor, the accelerometer bias's and the velocity random walk. The filter's elevation
channel (z, z_dot, b_a with the defaults; the laser at 10 Hz, 1.53 mm; two GNSS antennas at 14
mm) says so before any run: 3.5 s into a run, the elevation's standard deviation after 2 s
without the laser is 4.3 mm (2.4 mm for a filter that has run for 30 s); after 1 s without GNSS,
7.6 mm (3.7 mm). Measured: 3.38 mm for the blocked beam, 2.51 mm for the lost fix."""

import numpy as np
import pytest
from known_limits import set_up

from dozer_drake.loading import load_scenario, load_study
from dozer_drake.model import ekf
from dozer_drake.systems.sensors import sensor_noise
from dozer_drake.systems.world_sensors import WORLD_STREAMS

pytestmark = pytest.mark.slow

DURATION_S = 7.0
LIMIT_M = 2e-3

dead_reckoning = pytest.mark.xfail(
    strict=True, raises=AssertionError,
    reason="Known limit of the sensors (tests/test_sensor_faults.py's docstring): without the "
    "world sensor the chassis IMU's vertical acceleration carries the elevation, and its "
    "error grows to several mm within 1-2 s (the rate learned from the world sensor, the "
    "accelerometer's bias, its velocity random walk)")


def _run(suite: str, fault: dict):
    from dozer_drake.simulation import simulate

    study = load_study("sensing")
    overrides = dict(study.overrides) | {"sensing.estimator": "ekf", "sensing.suite": suite,
                                         "duration_s": DURATION_S} | fault
    return simulate(load_scenario("trench", overrides=overrides))


def _edge_shift(suite: str, fault: dict):
    nominal, faulty = _run(suite, {}), _run(suite, fault)
    shift = faulty.logs["edge_position"][:, 1] - nominal.logs["edge_position"][:, 1]
    return nominal, faulty, float(np.max(np.abs(shift)))


def _z_sigma(result) -> np.ndarray:
    covariance = result.logs["estimate_covariance"].reshape(-1, ekf.N, ekf.N)
    return np.sqrt(covariance[:, ekf.Z, ekf.Z])


@dead_reckoning
def test_a_blocked_beam_for_two_seconds_moves_the_edge_by_at_most_2_mm():
    nominal, blocked, shift = _edge_shift("laser", {"sensing.laser.blocked_s": "[[3.5, 5.5]]"})
    with set_up():
        # The fault happened: without the laser the elevation's uncertainty grows (the
        # accelerometer carries it), and it falls back once the beam returns; the edge moved.
        t = nominal.logs["time"]
        during = (t > 5.3) & (t < 5.5)
        assert np.min(_z_sigma(blocked)[during]) > 1.5 * np.max(_z_sigma(nominal)[during])
        assert _z_sigma(blocked)[-1] < 1.2 * _z_sigma(nominal)[-1]
        assert shift > 0.1e-3
    assert shift <= LIMIT_M, f"the blocked beam moved the edge by {shift * 1e3:.2f} mm"


@dead_reckoning
def test_a_lost_gnss_fix_for_one_second_moves_the_edge_by_at_most_2_mm():
    study = load_study("sensing")
    scenario = load_scenario("trench", overrides=dict(study.overrides))
    # The float solution's error is drawn once per fix loss (GnssParams.float_error_m per axis):
    # scaled so that the first antenna's elevation jumps by exactly 0.3 m.
    draws = sensor_noise(scenario.sensors.seed, WORLD_STREAMS["gnss_blade_float"], 0, 4)
    fault = {"sensing.gnss.fix_loss_s": "[[3.5, 4.5]]",
             "sensing.gnss.float_error_m": 0.3 / abs(float(draws[1]))}
    nominal, lost, shift = _edge_shift("gnss_blade", fault)
    with set_up():
        t = nominal.logs["time"]
        during = (t > 4.3) & (t < 4.5)
        assert np.min(_z_sigma(lost)[during]) > np.max(_z_sigma(nominal)[during])
        assert shift > 0.1e-3
    assert shift <= LIMIT_M, f"the lost fix moved the edge by {shift * 1e3:.2f} mm"
