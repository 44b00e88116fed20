"""SampledSensor and the dozer's sensors: sampling, lag, quantisation, bus delay, and noise
statistics against the settings (exact moments of the quantised normal distribution)."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from dozer_drake.parameters import (BodySensorParams, JointSensorParams, PressureSensorParams,
                                    SensorParams)
from dozer_drake.systems.sensors import STREAMS, SampledSensor, make_sensors, sensor_noise

H = 0.01


def _simulate(sensors: dict, sources: dict, period: float, samples: int,
              initialize: bool = True) -> dict:
    """The held outputs of sensors (by name, each fed by its source) logged at 0, period,
    2 period, ... samples period: a log at t_k sees the value held before that instant's
    update, so column 0 is what the sensor reads before its first sample and column k + 1 is
    its output after sample k. initialize False: lag and history start at zero."""
    builder = DiagramBuilder()
    loggers = {}
    for name, sensor in sensors.items():
        builder.AddSystem(sensor)
        source = builder.AddSystem(sources[name])
        builder.Connect(source.get_output_port(), sensor.get_input_port())
        loggers[name] = LogVectorOutput(sensor.get_output_port(), builder, period)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if initialize:
        for sensor in sensors.values():
            sensor.initialize(sensor.GetMyMutableContextFromRoot(context))
    simulator.AdvanceTo((samples + 0.5) * period)
    return {name: logger.FindLog(context).data()[:, :samples + 1].T
            for name, logger in loggers.items()}


def _readings(sensor: SampledSensor, source, samples: int, initialize: bool = True
              ) -> np.ndarray:
    """The sensor's output after each of its samples 0..samples-1 (see `_simulate`)."""
    return _simulate({"s": sensor}, {"s": source}, sensor.sample_period_s, samples,
                     initialize)["s"][1:]


def _normal_cdf(z):
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def _quantised_normal_moments(mean: float, std: float, quantum: float
                              ) -> tuple[float, float, float]:
    """Exact mean, variance and fourth central moment of round(X / q) q for
    X ~ N(mean, std^2)."""
    if quantum == 0:
        return mean, std**2, 3 * std**4
    if std == 0:
        return round(mean / quantum) * quantum, 0.0, 0.0
    levels = np.arange(math.floor((mean - 8 * std) / quantum) - 1,
                       math.ceil((mean + 8 * std) / quantum) + 2) * quantum
    p = np.array([_normal_cdf((v + quantum / 2 - mean) / std)
                  - _normal_cdf((v - quantum / 2 - mean) / std) for v in levels])
    m = float(p @ levels)
    return m, float(p @ (levels - m) ** 2), float(p @ (levels - m) ** 4)


def _quantise(value, quantum):
    """round(value / q) q per channel (q = 0: unchanged), written here apart from the sensor's."""
    value, quantum = np.asarray(value, dtype=float), np.asarray(quantum, dtype=float)
    safe = np.where(quantum > 0, quantum, 1.0)
    return np.where(quantum > 0, np.round(value / safe) * safe, value)


def test_noise_is_a_function_of_seed_stream_and_sample_only():
    a = sensor_noise(3, 1, 17, 4)
    assert np.array_equal(a, sensor_noise(3, 1, 17, 4))
    assert not np.allclose(a, sensor_noise(3, 2, 17, 4))
    assert not np.allclose(a, sensor_noise(4, 1, 17, 4))
    assert not np.allclose(a, sensor_noise(3, 1, 18, 4))


@pytest.mark.parametrize("size", [2, 3])
def test_successive_samples_never_share_a_draw(size):
    """Each sample's normals come from counter blocks of its own: no draw repeats over 20000
    samples (normals by rejection sometimes take more than one block's 4 words; blocks
    counted on from the sample's number would then hand the next sample's draws out again)."""
    draws = np.concatenate([sensor_noise(7, 2, k, size) for k in range(20000)])
    assert np.unique(draws).size == draws.size


def test_noise_free_sensor_samples_and_holds_the_input():
    ramp = TrajectorySource(PiecewisePolynomial.FirstOrderHold([0.0, 1.0], [[0.0, 1.0]]))
    readings = _readings(SampledSensor(1, H, 0.0), ramp, 20)
    np.testing.assert_allclose(readings[:, 0], H * np.arange(20), atol=1e-12)


def test_bus_delay_returns_the_sample_of_delay_steps_before():
    ramp = TrajectorySource(PiecewisePolynomial.FirstOrderHold([0.0, 1.0], [[0.0, 1.0]]))
    readings = _readings(SampledSensor(1, H, 0.0, delay_steps=3), ramp, 20)
    expected = H * (np.arange(20) - 3)
    expected[:3] = 0.0  # the initial reading fills the bus before the first samples
    np.testing.assert_allclose(readings[:, 0], expected, atol=1e-12)


def test_first_order_lag_against_its_closed_form():
    tau, step = 0.03, 2.0
    source = ConstantVectorSource([step])
    sensor = SampledSensor(1, H, 0.0, time_constant_s=tau)
    builder_readings = _readings(sensor, source, 30, initialize=False)[:, 0]
    alpha = 1.0 - math.exp(-H / tau)
    expected = step * (1.0 - (1.0 - alpha) ** np.arange(1, 31))
    np.testing.assert_allclose(builder_readings, expected, rtol=1e-12)


def test_quantisation_rounds_to_the_nearest_level():
    q = 0.25
    readings = _readings(SampledSensor(1, H, 0.0, bias=[0.05], quantum=q),
                         ConstantVectorSource([1.31]), 3)
    np.testing.assert_array_equal(readings[:, 0], [1.25, 1.25, 1.25])  # 1.36 -> 1.25


def test_initialize_fills_the_lag_and_the_bus_with_the_reading_of_the_initial_input():
    """A non-zero initial input (a zeroed history or lag would read 0 or a fraction of it):
    before the first sample and through the whole delay window the output is the noise-free,
    biased, quantised reading of that input; then the samples follow, with the lag still at
    the input (its first sample is the input plus bias and noise, not a step response)."""
    x0, bias, quantum = np.array([2.0, -1.3]), np.array([0.1, -0.2]), np.array([0.25, 0.0])
    std, delay, seed, stream = np.array([0.3, 0.05]), 3, 4, 9
    sensor = SampledSensor(2, H, std, bias=bias, quantum=quantum, time_constant_s=[0.05, 0.02],
                           delay_steps=delay, seed=seed, stream=stream)
    context = sensor.CreateDefaultContext()
    sensor.get_input_port().FixValue(context, x0)
    sensor.initialize(context)
    reading = _quantise(x0 + bias, quantum)
    assert not np.allclose(reading, 0.0)
    np.testing.assert_array_equal(sensor.get_output_port().Eval(context), reading)

    log = _simulate({"s": sensor}, {"s": ConstantVectorSource(x0)}, H, delay + 5)["s"]
    np.testing.assert_array_equal(log[:delay + 1], np.tile(reading, (delay + 1, 1)))
    for k in range(5):  # sample k reaches the output delay samples later
        expected = _quantise(x0 + bias + std * sensor_noise(seed, stream, k, 2), quantum)
        np.testing.assert_allclose(log[delay + 1 + k], expected, rtol=1e-14, atol=1e-14)


# --- The dozer's sensors from their settings ----------------------------------------------

SPOOL_FREQUENCY_RAD_S = 2 * math.pi * 11
DISTINCT = SensorParams(
    enabled=True, seed=23, sample_period_s=0.004, measure_spool=True, spool_noise=5e-3,
    joint=JointSensorParams(angle_resolution_rad=1e-3, angle_noise_rad=2.5e-3,
                            angle_bias_rad=4e-3, rate_noise_rad_s=6.5e-3,
                            rate_bias_rad_s=-9e-3),
    pressure=PressureSensorParams(full_scale_pa=30e6, noise_pa=0.15e6, bias_pa=[0.4e6, -0.25e6],
                                  resolution_bits=8, time_constant_s=3e-3),
    body=BodySensorParams(pitch_noise_rad=1.3e-2, pitch_bias_rad=2e-2,
                          pitch_rate_noise_rad_s=3e-2, pitch_rate_bias_rad_s=-4.5e-2,
                          speed_noise_m_s=0.07, position_noise_m=0.11))
"""Sensor settings with every field distinct from the defaults and from each other (by a
factor of 1.5 or more, or in sign), so that a field wired to the wrong channel shows in the
statistics below."""


def _expected(params: SensorParams, omega: float) -> dict:
    """Per sensor and channel (std, bias, quantum, time constant) read from the settings."""
    j, p, b = params.joint, params.pressure, params.body
    quantum = p.full_scale_pa / 2**p.resolution_bits if p.resolution_bits else 0.0
    return {
        "joint": ([j.angle_noise_rad, j.rate_noise_rad_s], [j.angle_bias_rad, j.rate_bias_rad_s],
                  [j.angle_resolution_rad, 0.0], [0.0, 0.0]),
        "pressures": ([p.noise_pa] * 2, p.bias_pa, [quantum] * 2, [p.time_constant_s] * 2),
        "body_pose": ([b.position_noise_m, b.position_noise_m, b.pitch_noise_rad],
                      [0.0, 0.0, b.pitch_bias_rad], [0.0] * 3, [0.0] * 3),
        # z_dot is not sensed: it passes exact.
        "body_velocity": ([b.speed_noise_m_s, 0.0, b.pitch_rate_noise_rad_s],
                          [0.0, 0.0, b.pitch_rate_bias_rad_s], [0.0] * 3, [0.0] * 3),
        "spool": ([params.spool_noise, params.spool_noise * omega], [0.0, 0.0], [0.0, 0.0],
                  [0.0, 0.0]),
    }


TRUE = {"joint": [0.1234567, 0.02], "pressures": [12.345e6, 7.89e6],
        "body_pose": [3.0, 0.2, 0.05], "body_velocity": [1.0, -0.3, 0.01], "spool": [0.3, 1.5]}
"""Constant true signals of each sensor (SI units, pressures in Pa)."""


def _dozer_readings(params: SensorParams, samples: int, sources=None, delay_steps: int = 0
                    ) -> dict:
    """All the dozer's sensors of `params` in one diagram (constant inputs TRUE unless given):
    their logs at the settings' sample period (see `_simulate`)."""
    sensors = make_sensors(params, delay_steps, SPOOL_FREQUENCY_RAD_S)
    sources = sources or {name: ConstantVectorSource(TRUE[name]) for name in sensors}
    return _simulate(sensors, sources, params.sample_period_s, samples)


STATISTICS_SAMPLES = 4000


@pytest.fixture(scope="module")
def distinct_readings():
    return _dozer_readings(DISTINCT, STATISTICS_SAMPLES)


@pytest.mark.parametrize("name", ["joint", "pressures", "body_pose", "body_velocity", "spool"])
def test_each_dozer_sensor_reads_with_the_noise_bias_and_quantum_of_its_settings(
        name, distinct_readings):
    """4000 samples of each sensor at a constant input, logged at the settings' sample period:
    per channel, the sample mean and variance against the exact moments of the quantised,
    biased normal reading with the std, bias and quantum taken from the SensorParams fields
    (tolerances: 4.5 standard errors, the variance's from the exact fourth moment); quantised
    channels on the grid of their quantum and using neighbouring levels, unquantised ones
    continuous, noise-free ones exact."""
    stds, biases, quanta, _ = _expected(DISTINCT, SPOOL_FREQUENCY_RAD_S)[name]
    readings, true, n = distinct_readings[name][1:], np.array(TRUE[name]), STATISTICS_SAMPLES
    assert readings.shape == (n, len(stds))
    for i, (std, bias, quantum) in enumerate(zip(stds, biases, quanta, strict=True)):
        measured = readings[:, i]
        mean, variance, fourth = _quantised_normal_moments(true[i] + bias, std, quantum)
        if std == 0:
            np.testing.assert_allclose(measured, mean, rtol=0, atol=1e-12 * max(1, abs(mean)))
            continue
        assert abs(measured.mean() - mean) < 4.5 * math.sqrt(variance / n), (name, i)
        assert abs(measured.var() - variance) < 4.5 * math.sqrt(
            (fourth - variance**2) / n), (name, i)
        # Successive samples are independent (lag-1 autocorrelation ~ N(0, 1/N)): one sample
        # per log, as the settings' period would not give if the sensor sampled slower.
        centred = measured - measured.mean()
        assert abs(centred[1:] @ centred[:-1] / (centred @ centred)) < 4.5 / math.sqrt(n)
        if quantum > 0:
            levels = np.unique(np.round(measured / quantum))
            np.testing.assert_allclose(measured / quantum, np.round(measured / quantum),
                                       rtol=0, atol=1e-9)
            assert np.min(np.diff(levels)) == 1, (name, i)  # neighbouring levels are hit
        else:  # no grid: (nearly) every reading its own value, where a quantum gives few
            assert np.unique(measured).size > 0.99 * n, (name, i)


def test_dozer_sensors_lag_and_delay_a_step_as_their_settings_say():
    """Noise-free DISTINCT sensors, delay 2, each input stepping between samples 0 and 1:
    the output is the reading of the initial input until sample 1 reaches it two samples
    later, then the quantised, biased lag response z_k = x1 - (x1 - x0) (1 - a)^k with
    a = 1 - exp(-h / tau) from the settings' time constant (a = 1: no lag), sampled at the
    settings' period."""
    params = dataclasses.replace(
        DISTINCT, spool_noise=0.0,
        joint=dataclasses.replace(DISTINCT.joint, angle_noise_rad=0.0, rate_noise_rad_s=0.0),
        pressure=dataclasses.replace(DISTINCT.pressure, noise_pa=0.0),
        body=dataclasses.replace(DISTINCT.body, pitch_noise_rad=0.0, pitch_rate_noise_rad_s=0.0,
                                 speed_noise_m_s=0.0, position_noise_m=0.0))
    h, delay, samples = params.sample_period_s, 2, 8
    step = {"joint": [0.05, 0.03], "pressures": [10e6, -6e6], "body_pose": [0.5, -0.2, 0.04],
            "body_velocity": [-0.4, 0.25, 0.03], "spool": [-0.5, 2.0]}
    sources = {name: TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        [0.0, h / 2, 1.0], np.array([TRUE[name], np.add(TRUE[name], step[name]),
                                     np.add(TRUE[name], step[name])]).T)) for name in TRUE}
    logs = _dozer_readings(params, samples, sources, delay_steps=delay)
    k = np.arange(samples)[:, None]
    for name, (_, bias, quantum, tau) in _expected(params, SPOOL_FREQUENCY_RAD_S).items():
        x0, x1 = np.array(TRUE[name]), np.add(TRUE[name], step[name])
        a = np.array([1.0 - math.exp(-h / t) if t > 0 else 1.0 for t in tau])
        lag = x1 - (x1 - x0) * (1.0 - a) ** k  # sample k (k = 0 before the step: x0)
        expected = np.vstack([np.tile(x0, (delay + 1, 1)), lag[:samples - delay]])
        # Rounding only: the closed form against the sensor's recursion.
        np.testing.assert_allclose(logs[name], _quantise(expected + bias, quantum),
                                   rtol=1e-12, atol=1e-9, err_msg=name)
    # The pressures' lag is not negligible at this period: a = 0.74 on the first sample.
    assert abs(logs["pressures"][delay + 2, 0] - TRUE["pressures"][0] - step["pressures"][0]
               ) > 0.2 * step["pressures"][0]


def test_each_dozer_sensor_draws_its_own_noise_stream():
    """Unquantised sensors at constant inputs: each sensor's noise, (reading - input - bias)
    / std, is the counter-based draw of its own stream (STREAMS[name]) at the settings' seed,
    sample by sample, and no two sensors share a stream (their first channels' draws are
    uncorrelated)."""
    params = dataclasses.replace(
        DISTINCT, joint=dataclasses.replace(DISTINCT.joint, angle_resolution_rad=0.0),
        pressure=dataclasses.replace(DISTINCT.pressure, resolution_bits=0))
    samples = 400
    logs = _dozer_readings(params, samples)
    draws = {}
    for name, (stds, biases, _, _) in _expected(params, SPOOL_FREQUENCY_RAD_S).items():
        noisy = np.array(stds) > 0
        noise = (logs[name][1:] - np.array(TRUE[name]) - biases)[:, noisy] / np.array(stds)[noisy]
        expected = np.array([sensor_noise(params.seed, STREAMS[name], k, len(stds))[noisy]
                             for k in range(samples)])
        # Rounding: a reading of 1e7 Pa carries 2e-9 Pa, 1e-14 of the pressure noise's std.
        np.testing.assert_allclose(noise, expected, rtol=0, atol=1e-9, err_msg=name)
        draws[name] = noise[:, 0]
    names = list(draws)
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            correlation = np.corrcoef(draws[names[a]], draws[names[b]])[0, 1]
            assert abs(correlation) < 4.5 / math.sqrt(samples), (names[a], names[b])


@pytest.mark.parametrize("change", ["pressure noise off", "joint noise doubled"])
def test_changing_one_sensors_noise_leaves_every_other_sensors_readings_bit_identical(change):
    """All sensors in one diagram: switching the pressure noise off, or doubling the joint's,
    changes that sensor's readings and leaves every other sensor's bit for bit."""
    if change == "pressure noise off":
        changed, other = "pressures", dataclasses.replace(
            DISTINCT, pressure=dataclasses.replace(DISTINCT.pressure, noise_pa=0.0))
    else:
        changed, other = "joint", dataclasses.replace(
            DISTINCT, joint=dataclasses.replace(DISTINCT.joint, angle_noise_rad=5e-3,
                                                rate_noise_rad_s=1.3e-2))
    base, varied = _dozer_readings(DISTINCT, 200), _dozer_readings(other, 200)
    assert base.keys() == varied.keys()
    for name in base:
        if name == changed:
            assert not np.array_equal(base[name], varied[name]), name
        else:
            np.testing.assert_array_equal(base[name], varied[name], err_msg=name)


def test_same_seed_same_noise_bit_for_bit_and_another_seed_other_noise():
    def run(seed):
        sensor = make_sensors(SensorParams(enabled=True, seed=seed), 0, 60.0)["pressures"]
        return _readings(sensor, ConstantVectorSource([10e6, 5e6]), 50)

    assert np.array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_spool_is_not_measured_by_default():
    assert "spool" not in make_sensors(SensorParams(enabled=True), 0, 60.0)
