"""The blade-state EKF (model.ekf, systems.estimator): against an independent linear Kalman
filter on the linear special case, a late measurement applied by re-propagation against the
same measurement on time, the Mahalanobis gate, NEES consistency on the filter's own (nominal)
model, and in closed loop with every noise and offset zero the estimate equal to the truth."""

import dataclasses
import math

import numpy as np
import pytest

from dozer_drake.build.estimation import ekf_model
from dozer_drake.loading import load_scenario, with_overrides
from dozer_drake.model import ekf
from dozer_drake.parameters import ArmParams

ARM = ArmParams()
H = 0.01
IMU_STD = {"pitch": 1.7e-4, "pitch_rate": 8.6e-4, "theta1": 1.2e-4, "theta1_rate": 8.6e-4}
LASER = ekf.WorldSensorModel("laser", "laser", (3.25, 2.2), (1.5e-3**2,),
                             plane=(2.8, 0.01, 0.0))
GNSS = ekf.WorldSensorModel("gnss_blade", "gnss", (3.05, 2.6),
                            (0.008**2, 0.014**2, 0.3**2, 0.3**2), mount="arm", antennas=2)
ACCELERATION = {"z": 0.05, "pitch": 0.05, "theta1": 0.3}
WALKS = {"pitch_offset": 1e-5, "gyro_bias": 1e-5, "joint_gyro_bias": 1e-5}
X0_STD = np.array([0.05, 1.7e-4, 0.05, 8.6e-4, 8.7e-4, 1e-4, 1.2e-4, 8.6e-4, 1e-4, 2e-3])
X_BODY = 1.0


def _model(imu_std=IMU_STD, world=(LASER, GNSS), history_s=0.2, gate=0.9999):
    return ekf.make_ekf_model(ARM, H, imu_std, world, ACCELERATION, WALKS, gate, history_s)


def _imu(x, model, rng):
    """The machine's IMU vector for true state x, noisy per the model's variances."""
    imu = np.zeros(len(ekf.IMU))
    imu[0] = X_BODY
    for channel, variance in model.imu_variance.items():
        value, _ = ekf.imu_prediction(channel, x)
        imu[ekf.IMU.index(channel)] = value + math.sqrt(variance) * rng.standard_normal()
    return imu


def _world_message(sensor, x, stamp, rng):
    if sensor.kind == "laser":
        value, _ = ekf.laser_prediction(_model(), sensor, X_BODY, x)
        return np.array([stamp, value + math.sqrt(sensor.variance[0]) * rng.standard_normal(),
                         1.0])
    position, _ = ekf.antenna_prediction(_model(), sensor, X_BODY, x)
    values = [stamp]
    for _ in range(sensor.antennas):
        values += list(position + np.sqrt(sensor.variance[:2]) * rng.standard_normal(2)) + [1.0]
    return np.array(values)


def _truth(model, steps, rng, x0):
    """The nominal model's own truth: x_{k+1} = F x_k + w_k, w_k ~ N(0, Q)."""
    root = np.linalg.cholesky(model.Q + 1e-30 * np.eye(ekf.N))
    xs = [x0]
    for _ in range(steps):
        xs.append(model.F @ xs[-1] + root @ rng.standard_normal(ekf.N))
    return np.array(xs)


def test_linear_special_case_matches_an_independent_kalman_filter():
    """IMU channels only (z read directly, as with imu_only): every model is linear, and the
    sequential scalar updates with the Joseph form equal one textbook vector update."""
    imu_std = IMU_STD | {"z": 0.01, "z_dot": 0.02}
    model = _model(imu_std, world=())
    rng = np.random.default_rng(1)
    x0 = np.zeros(ekf.N)
    truth = _truth(model, 50, rng, x0)
    memory = ekf.initial_memory(model, 0, x0, np.diag(X0_STD**2), np.zeros(len(ekf.IMU)))
    channels = list(model.imu_variance)
    H_matrix = np.array([ekf.imu_prediction(c, np.zeros(ekf.N))[1] for c in channels])
    R = np.diag([model.imu_variance[c] for c in channels])
    x, P = x0.copy(), np.diag(X0_STD**2)
    for k in range(1, 51):
        imu = _imu(truth[k], model, rng)
        memory = ekf.advance(model, memory, imu, [])
        # The textbook filter: predict, then one vector update.
        x, P = model.F @ x, model.F @ P @ model.F.T + model.Q
        y = np.array([imu[ekf.IMU.index(c)] for c in channels])
        S = H_matrix @ P @ H_matrix.T + R
        K = P @ H_matrix.T @ np.linalg.inv(S)
        x, P = x + K @ (y - H_matrix @ x), (np.eye(ekf.N) - K @ H_matrix) @ P
        np.testing.assert_allclose(memory.steps[-1].x, x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(memory.steps[-1].P, P, rtol=1e-7, atol=1e-18)
    assert memory.rejected == 0


def _run(model, truth, delivery, rng_seed=2):
    """The filter over the truth with a laser and GNSS message every 10 samples (from 10 to
    the 11th last sample, so that each is delivered in every run below); delivery(k) is the
    sample at which the message of sample k reaches the filter."""
    rng = np.random.default_rng(rng_seed)
    imus = [_imu(x, model, rng) for x in truth]
    messages = {k: [_world_message(s, truth[k], k * H, rng) for s in model.world]
                for k in range(10, len(truth) - 10, 10)}
    memory = ekf.initial_memory(model, 0, truth[0], np.diag(X0_STD**2), imus[0])
    held = [np.array([-1.0] + [0.0] * (2 if s.kind == "laser" else 3 * s.antennas))
            for s in model.world]
    for k in range(1, len(truth)):
        for stamp_k, message in messages.items():
            if delivery(stamp_k) == k:
                held = message
        memory = ekf.advance(model, memory, imus[k], held)
    return memory


def test_a_late_measurement_is_applied_at_its_time_stamp():
    model = _model()
    truth = _truth(model, 200, np.random.default_rng(3), np.zeros(ekf.N))
    on_time = _run(model, truth, lambda k: k)
    late = _run(model, truth, lambda k: k + 4)  # 40 ms late: re-propagated over 4 samples
    np.testing.assert_allclose(late.steps[-1].x, on_time.steps[-1].x, atol=1e-12)
    np.testing.assert_allclose(late.steps[-1].P, on_time.steps[-1].P, atol=1e-15)
    # Beyond the history (0.05 s = 5 samples), a message is dropped and counted.
    short = _model(history_s=0.05)
    dropped = _run(short, truth, lambda k: k + 8)
    assert dropped.dropped == 2 * len(range(10, len(truth) - 10, 10))  # laser and GNSS
    # Early messages (stamped after the filter's newest sample) wait for their sample.
    early = _run(model, truth, lambda k: max(k - 3, 1))
    np.testing.assert_allclose(early.steps[-1].x, on_time.steps[-1].x, atol=1e-12)


def test_the_gate_refuses_an_outlier_and_a_float_fix_is_weighted_as_float():
    model = _model(world=(GNSS,))
    x = np.zeros(ekf.N)
    memory = ekf.initial_memory(model, 0, x, np.diag(X0_STD**2), _imu(x, model,
                                                                      np.random.default_rng(0)))
    position, _ = ekf.antenna_prediction(model, GNSS, X_BODY, x)
    imu = np.zeros(len(ekf.IMU))
    imu[0] = X_BODY
    jump = position + np.array([0.0, 0.3])
    fixed = np.concatenate([[H], jump, [1.0], jump, [1.0]])
    gated = ekf.advance(model, memory, imu, [fixed])
    # Both antennas' z (0.3 m against sqrt(0.014^2 + P) ~ 0.05 m) refused; x agrees.
    assert gated.rejected == 2
    assert abs(gated.steps[-1].x[ekf.Z]) < 1e-3
    floating = np.concatenate([[H], jump, [0.0], jump, [0.0]])
    taken = ekf.advance(model, memory, imu, [floating])
    assert taken.rejected == 0
    # Weighted by the float variance, the jump moves z by far less than it would if fixed.
    assert 0 < taken.steps[-1].x[ekf.Z] < 0.3 * 2 * 0.05**2 / 0.3**2
    # A filter told to skip float solutions (the default, EkfSettings.float_solutions) does
    # exactly what it does with no message at all.
    skipping = _model(world=(dataclasses.replace(GNSS, uses_float=False),))
    start = ekf.initial_memory(skipping, 0, x, np.diag(X0_STD**2), imu)
    skipped = ekf.advance(skipping, start, imu, [floating])
    silent = ekf.advance(skipping, start, imu, [np.array([-1.0] + [0.0] * 6)])
    np.testing.assert_array_equal(skipped.steps[-1].x, silent.steps[-1].x)
    np.testing.assert_array_equal(skipped.steps[-1].P, silent.steps[-1].P)


def test_nees_is_consistent_on_the_nominal_model():
    """The normalised estimation error squared, averaged over 25 runs of the nominal model,
    inside its two-sided 95 % chi-square band for >= 90 % of the samples."""
    model = _model()
    runs, steps = 25, 300
    nees = np.zeros((runs, steps))
    for run in range(runs):
        rng = np.random.default_rng(100 + run)
        x0 = X0_STD * rng.standard_normal(ekf.N)
        truth = _truth(model, steps, rng, x0)
        imus = [_imu(x, model, rng) for x in truth]
        memory = ekf.initial_memory(model, 0, np.zeros(ekf.N), np.diag(X0_STD**2), imus[0])
        held = [np.array([-1.0, 0.0, 0.0]), np.array([-1.0] + [0.0] * 6)]
        for k in range(1, steps + 1):
            if k % 10 == 2:  # 20 ms latency
                held = [_world_message(s, truth[k - 2], (k - 2) * H, rng) for s in model.world]
            memory = ekf.advance(model, memory, imus[k], held)
            step = memory.steps[-1]
            error = truth[k] - step.x
            nees[run, k - 1] = error @ np.linalg.solve(step.P, error)
    mean = nees.mean(axis=0)
    low = ekf.chi_square_quantile(0.025, runs * ekf.N) / runs
    high = ekf.chi_square_quantile(0.975, runs * ekf.N) / runs
    inside = np.mean((mean >= low) & (mean <= high))
    assert inside >= 0.9, f"{inside:.2f} of the samples inside [{low:.2f}, {high:.2f}]"


def test_chi_square_quantiles_against_known_values():
    # Tabulated: chi2(0.95, 1) = 3.841, chi2(0.975, 9) = 19.023, chi2(0.025, 9) = 2.700.
    assert ekf.chi_square_quantile(0.95, 1) == pytest.approx(3.8415, abs=1e-3)
    assert ekf.chi_square_quantile(0.975, 9) == pytest.approx(19.023, abs=1e-3)
    assert ekf.chi_square_quantile(0.025, 9) == pytest.approx(2.700, abs=1e-3)


ZERO = {"sensors.enabled": True, "sensors.joint.angle_resolution_rad": 0.0,
        "sensors.joint.angle_noise_rad": 0.0, "sensors.joint.rate_noise_rad_s": 0.0,
        "sensors.joint.rate_bias_rad_s": 0.0, "sensors.pressure.noise_pa": 0.0,
        "sensors.pressure.bias_pa": "[0.0, 0.0]", "sensors.pressure.resolution_bits": 0,
        "sensors.body.pitch_noise_rad": 0.0, "sensors.body.pitch_bias_rad": 0.0,
        "sensors.body.pitch_rate_noise_rad_s": 0.0, "sensors.body.pitch_rate_bias_rad_s": 0.0,
        "sensors.body.speed_noise_m_s": 0.0, "sensing.estimator": "ekf",
        "sensing.ekf.pitch_offset_prior_rad": 0.0, "sensing.ekf.gyro_bias_prior_rad_s": 0.0,
        "sensing.ekf.pitch_offset_walk_rad_sqrt_s": 0.0,
        "sensing.ekf.gyro_bias_walk_rad_s_sqrt_s": 0.0, "sensing.laser.noise_m": 0.0,
        "sensing.laser.resolution_m": 0.0, "sensing.gnss.white_noise_m": "[0.0, 0.0]",
        "sensing.gnss.multipath_m": "[0.0, 0.0]", "sensing.accelerometer.noise_m_s2": 0.0,
        "sensing.accelerometer.bias_m_s2": 0.0,
        "sensing.ekf.accelerometer_bias_prior_m_s2": 0.0,
        "sensing.ekf.accelerometer_bias_walk_m_s2_sqrt_s": 0.0, "nmpc.timing.deadline_ms": "inf",
        "duration_s": 1.5}
"""Every sensor's noise, bias and quantum zero, and the filter told so."""


@pytest.mark.parametrize("suite", ["imu_only", "laser+gnss_blade+gnss_cab"])
def test_with_every_noise_zero_the_estimate_is_the_truth(suite, tmp_path):
    """Stationary body (the plant follows a moving prescribed body only to ~1e-9 m, which
    the sensors read and the truth log does not). The run's estimation metrics and figure
    agree: no estimation error."""
    from dozer_drake.analysis.estimation import estimation_metrics
    from dozer_drake.analysis.plotting import plot_estimation
    from dozer_drake.simulation import simulate

    scenario = with_overrides(load_scenario("stationary"), ZERO | {"sensing.suite": suite})
    result = simulate(scenario)
    logs = result.logs
    metrics = estimation_metrics(result)
    assert metrics["estimation_error_max_m"] < 1e-9
    assert metrics["control_share_max_m"] == pytest.approx(
        float(np.max(np.abs(result.world_error_m))), abs=1e-9)
    assert plot_estimation(result, tmp_path / "fig_estimation.png").stat().st_size > 10_000
    lag = round(scenario.measurement_age_s() / scenario.log_period_s)
    estimate, pose, joint = logs["estimate"][lag:], logs["body_pose"][:-lag], \
        logs["joint_state"][:-lag]
    for index, truth in ((ekf.Z, pose[:, 1]), (ekf.PITCH, pose[:, 2]),
                         (ekf.THETA, joint[:, 0]), (ekf.THETA_DOT, joint[:, 1])):
        np.testing.assert_allclose(estimate[:, index], truth, rtol=0, atol=1e-9)
    for index in (ekf.OFFSET, ekf.GYRO_BIAS, ekf.JOINT_BIAS, ekf.ACCELERATION_BIAS):
        np.testing.assert_allclose(estimate[:, index], 0.0, atol=1e-9)
    covariance = logs["estimate_covariance"].reshape(-1, ekf.N, ekf.N)
    assert np.all(np.diagonal(covariance, axis1=1, axis2=2) >= 0)


def test_the_model_reads_the_scenario_sensors():
    scenario = with_overrides(load_scenario("trench"), {"sensors.enabled": True,
                                                        "sensing.suite": "laser+gnss_cab",
                                                        "sensing.estimator": "ekf"})
    model, P0 = ekf_model(scenario)
    assert [s.name for s in model.world] == ["laser", "gnss_cab"]
    assert not model.world[1].horizontal  # the body's x is not the filter's to know
    assert "z" not in model.imu_variance  # the body's z is the world sensors' to measure
    q = scenario.sensors.joint.angle_resolution_rad
    assert model.imu_variance["theta1"] == pytest.approx(0.05e-3**2 + q**2 / 12)
    assert model.world[0].variance[0] == pytest.approx(1.5e-3**2 + 1e-3**2 / 12)
    imu_only = ekf_model(with_overrides(scenario, {"sensing.suite": "imu_only"}))[0]
    assert "z" in imu_only.imu_variance and not imu_only.world
    known = ekf_model(with_overrides(scenario, {"sensing.ekf.reads_body_elevation": True}))[0]
    assert {"z", "z_dot"} <= set(known.imu_variance) and len(known.world) == 2
    # Started at the inclination's reading: the pitch's error is the offset's, opposite.
    assert P0[ekf.OFFSET, ekf.OFFSET] == pytest.approx(8.7e-4**2)
    assert P0[ekf.PITCH, ekf.OFFSET] == pytest.approx(-8.7e-4**2)
    assert P0[ekf.PITCH, ekf.PITCH] == pytest.approx(8.7e-4**2 + 1.7e-4**2)


def test_without_horizontal_gnss_an_antennas_x_changes_nothing():
    vertical = ekf.WorldSensorModel("gnss_cab", "gnss", (-0.9, 3.3), GNSS.variance,
                                    mount="body", antennas=1, horizontal=False)
    model = _model(world=(vertical,))
    x = np.zeros(ekf.N)
    imu = np.zeros(len(ekf.IMU))
    imu[0] = X_BODY
    memory = ekf.initial_memory(model, 0, x, np.diag(X0_STD**2), imu)
    position, _ = ekf.antenna_prediction(model, vertical, X_BODY, x)
    shifted = np.concatenate([[H], position + np.array([0.05, 0.0]), [1.0]])
    plain = ekf.advance(model, memory, imu, [np.array([-1.0, 0.0, 0.0, 0.0])])
    moved = ekf.advance(model, memory, imu, [shifted])
    np.testing.assert_allclose(moved.steps[-1].x, plain.steps[-1].x, atol=1e-15)
    # Its z is applied: the covariance of z shrinks.
    assert moved.steps[-1].P[ekf.Z, ekf.Z] < plain.steps[-1].P[ekf.Z, ekf.Z]


def test_the_machines_own_sensors_are_not_gated():
    """A joint angle 50 sigma off its prediction (a hard acceleration) is still applied."""
    model = _model(world=())
    x = np.zeros(ekf.N)
    imu = np.zeros(len(ekf.IMU))
    memory = ekf.initial_memory(model, 0, x, np.diag(X0_STD**2), imu)
    imu[ekf.IMU.index("theta1")] = 50 * 1.2e-4
    moved = ekf.advance(model, memory, imu, [])
    assert moved.rejected == 0 and moved.steps[-1].x[ekf.THETA] > 1e-4


def test_the_vertical_acceleration_carries_the_elevation_and_its_rate():
    """The body under a constant acceleration a0, read with a bias b the filter knows: the
    trapezoid of the readings is exact, so z = a0 t^2 / 2 and z_dot = a0 t (hand-derived);
    the rate's variance grows by h^2 s_a^2 per sample (no other noise on it); a bias the
    filter does not know leaves z off by b t^2 / 2."""
    s_a, a0, b, steps = 6.8e-3, 0.3, 2e-3, 100
    model = ekf.make_ekf_model(ARM, H, IMU_STD, (), ACCELERATION, WALKS, 0.9999, 0.2,
                               acceleration_std=s_a)
    assert model.reads_acceleration
    imu = np.zeros(len(ekf.IMU))
    imu[ekf.Z_DDOT] = a0 + b
    P0 = np.diag(X0_STD**2)
    P0[[ekf.Z, ekf.Z_DOT, ekf.ACCELERATION_BIAS], [ekf.Z, ekf.Z_DOT, ekf.ACCELERATION_BIAS]] = 0
    for known_bias, z_expected in ((b, 0.5 * a0 * (steps * H) ** 2),
                                   (0.0, 0.5 * (a0 + b) * (steps * H) ** 2)):
        x0 = np.zeros(ekf.N)
        x0[ekf.ACCELERATION_BIAS] = known_bias
        memory = ekf.initial_memory(model, 0, x0, P0, imu)
        for _ in range(steps):
            memory = ekf.advance(model, memory, imu, [])
        step = memory.steps[-1]
        assert step.x[ekf.Z] == pytest.approx(z_expected, abs=1e-12)
        assert step.x[ekf.Z_DOT] == pytest.approx((a0 + b - known_bias) * steps * H,
                                                  abs=1e-12)
        assert step.P[ekf.Z_DOT, ekf.Z_DOT] == pytest.approx(steps * H**2 * s_a**2,
                                                             rel=1e-9)


def test_the_accelerometer_is_read_with_a_world_suite_only():
    scenario = with_overrides(load_scenario("stationary"), {
        "sensors.enabled": True, "sensing.suite": "laser", "sensing.estimator": "ekf"})
    assert ekf_model(scenario)[0].reads_acceleration
    for change in ({"sensing.suite": "imu_only"}, {"sensing.ekf.reads_body_elevation": True},
                   {"sensing.ekf.reads_acceleration": False}):
        assert not ekf_model(with_overrides(scenario, change))[0].reads_acceleration
    # The machine carries the accelerometer exactly when the filter reads it, with its settings.
    from dozer_drake.build.machine import build_machine
    from dozer_drake.build.world_sensing import ACCELEROMETER
    from dozer_drake.build.lookup import find_system

    machine = build_machine(scenario)
    sensor = find_system(machine, ACCELEROMETER)
    assert sensor.noise_std[0] == 6.8e-3 and sensor.bias[0] == 1e-3
    assert not build_machine(with_overrides(scenario, {"sensing.suite": "imu_only"})
                             ).HasSubsystemNamed(ACCELEROMETER)
