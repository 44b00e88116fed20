"""ComplementaryFilter against hand-derived values: a pass-through at tau = 0, exact on any
motion whose rate it is given exactly, the steady offset b tau of a gyro bias, and the fused
angle's noise variance from its recursion."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from dozer_drake.systems.measurement_filter import ComplementaryFilter
from dozer_drake.systems.sensors import SampledSensor

H = 0.01


def _run(source, size, tau, duration_s, sensor=None):
    """The filter on a source (through a sensor if given), logged once per sample just
    before each update: (times, inputs, outputs)."""
    builder = DiagramBuilder()
    source = builder.AddSystem(source)
    port = source.get_output_port()
    if sensor is not None:
        builder.AddSystem(sensor)
        builder.Connect(port, sensor.get_input_port())
        port = sensor.get_output_port()
    fusion = builder.AddSystem(ComplementaryFilter(size, H, tau))
    builder.Connect(port, fusion.get_input_port())
    measured = LogVectorOutput(port, builder, H)
    fused = LogVectorOutput(fusion.get_output_port(), builder, H)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if sensor is not None:
        sensor.initialize(sensor.GetMyMutableContextFromRoot(context))
    fusion.initialize(fusion.GetMyMutableContextFromRoot(context))
    simulator.AdvanceTo(duration_s)
    return (measured.FindLog(context).sample_times(), measured.FindLog(context).data(),
            fused.FindLog(context).data())


def test_a_zero_time_constant_passes_the_angle_and_every_rate_through():
    knots = np.array([[0.0, 0.3, 0.1, 0.4], [0.0, 1.0, -2.0, 0.5], [1.0, 0.0, 0.3, 0.2],
                      [0.5, -0.5, 2.0, 0.0]])
    source = TrajectorySource(PiecewisePolynomial.FirstOrderHold([0.0, 0.1, 0.2, 0.3], knots))
    _, measured, fused = _run(source, 2, [0.0, 0.0], 0.3)
    np.testing.assert_array_equal(fused, measured)


def test_the_output_follows_the_recursion_on_the_sensors_samples():
    """q = sin(3t) and its rate through a noise-free sensor: each logged output is
    a (previous output + h v_previous) + (1 - a) q_newest, computed here from the logs."""
    tau = 0.2
    a = tau / (tau + H)
    times = np.linspace(0.0, 1.0, 1001)
    source = TrajectorySource(PiecewisePolynomial.CubicShapePreserving(
        times, np.vstack([np.sin(3 * times), 3 * np.cos(3 * times)]),
        zero_end_point_derivatives=False))
    _, measured, fused = _run(source, 1, tau, 1.0, SampledSensor(2, H, 0.0))
    q, v = measured
    expected = [q[0]]
    for k in range(1, q.size):
        expected.append(a * (expected[-1] + H * v[k - 1]) + (1 - a) * q[k])
    np.testing.assert_allclose(fused[0], expected, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(fused[1], v)


def test_a_constant_rate_is_followed_exactly_after_the_start():
    """q = q0 + c t, v = c: the gyro step h c is exact, so the only error is the start's (the
    sensor's initial reading stands for a sample before t = 0, one step h c behind in time),
    which decays as a^k h c by hand (k >= 1; the output starts at the reading)."""
    tau, c = 0.2, 0.3
    a = tau / (tau + H)
    source = TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        [0.0, 2.0], np.array([[0.1, 0.1 + 2 * c], [c, c]])))
    _, measured, fused = _run(source, 1, tau, 1.0, SampledSensor(2, H, 0.0))
    k = np.arange(measured.shape[1])
    np.testing.assert_allclose(fused[0] - measured[0], (k > 0) * a**k * H * c, rtol=1e-9,
                               atol=1e-15)


def test_a_gyro_bias_leaves_the_steady_offset_bias_times_tau():
    """Constant angle, rate reading b: e = a (e + h b) at steady state, e = b tau."""
    tau, bias = 0.2, 4.85e-5
    _, _, fused = _run(ConstantVectorSource([0.1, bias]), 1, tau, 4.0)
    assert fused[0, -1] - 0.1 == pytest.approx(bias * tau, rel=1e-6)


def test_fused_noise_variance_matches_its_recursion():
    """White angle noise s_q and rate noise s_v, constant truth: e_k = a (e_{k-1} + h w_{k-1})
    + (1 - a) n_k, stationary variance (a^2 h^2 s_v^2 + (1 - a)^2 s_q^2) / (1 - a^2); at
    tau = s_q / s_v it is close to its minimum and well below s_q^2."""
    s_q, s_v = 1.7e-4, 0.86e-3
    tau = s_q / s_v
    a = tau / (tau + H)
    sensor = SampledSensor(2, H, [s_q, s_v], seed=3, stream=7)
    _, measured, fused = _run(ConstantVectorSource([0.0, 0.0]), 1, tau, 150.0, sensor)
    error = fused[0, 500:]  # past the start-up
    expected = (a**2 * H**2 * s_v**2 + (1 - a) ** 2 * s_q**2) / (1 - a**2)
    # Sample variance of a correlated series (correlation time about tau / h = 20 samples):
    # about 14 000 / 40 independent samples, a relative standard error near 8 %.
    assert np.var(error) == pytest.approx(expected, rel=0.25)
    assert np.std(measured[0]) == pytest.approx(s_q, rel=0.05)
    assert np.sqrt(expected) < s_q / 3


def test_bad_settings_are_refused_naming_them():
    with pytest.raises(ValueError, match="time_constants_s"):
        ComplementaryFilter(1, H, -0.1)
