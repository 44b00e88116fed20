"""BodyRateFilter (systems.body_rate_filter): the previewer's smoothed body rates."""

import numpy as np
import pytest

from dozer_drake.loading import load_scenario
from dozer_drake.systems.body_rate_filter import BodyRateFilter, tracking_filter_step

H, TAU = 0.01, 0.1


def _discrete_lyapunov(a, q):
    """P = A P A^T + Q, by vectorisation: (I - A kron A) vec(P) = vec(Q)."""
    n = a.shape[0]
    return np.linalg.solve(np.eye(n * n) - np.kron(a, a), q.ravel()).reshape(n, n)


def _run(filt, readings):
    context = filt.CreateDefaultContext()
    port = filt.get_input_port()
    port.FixValue(context, readings[0])
    filt.initialize(context)
    out = []
    for reading in readings:
        port.FixValue(context, reading)
        context.SetDiscreteState(filt.EvalUniquePeriodicDiscreteUpdate(context).value())
        out.append(filt.GetOutputPort("body_velocity").Eval(context).copy())
    return np.array(out)


def test_a_steadily_changing_rate_is_tracked_without_lag():
    """r = r0 + a t (a body pitching at a constant acceleration): the error decays as
    (1 - h / tau)^k (a double pole) to exactly zero, where a first-order filter of the same
    time constant would lag by a tau. The forward-Euler step from the reading r_k gives
    r_(k+1): in the diagram the update at t_k reads the sample held since t_(k-1), so the
    output is the rate at t_k."""
    t = H * np.arange(400)
    slopes = np.array([0.0, 0.05, 0.02])
    readings = np.array([1.0, -0.02, 0.003]) + t[:, None] * slopes
    out = _run(BodyRateFilter(H, TAU), readings)
    error = out[-1] - (readings[-1] + H * slopes)
    assert np.max(np.abs(error)) < 1e-9
    assert abs(out[50, 2] - readings[50, 2]) > 0.0  # it does start lagging


def test_white_noise_is_reduced_as_the_discrete_lyapunov_equation_says():
    """White rate noise of std s through the filter: the output's variance is s^2 times the
    (0, 0) entry of the solution of P = A P A^T + b b^T for its state-space form."""
    a = np.array([[1.0 - 2.0 * H / TAU, H], [-H / TAU**2, 1.0]])
    b = np.array([[2.0 * H / TAU], [H / TAU**2]])
    expected = np.sqrt(_discrete_lyapunov(a, b @ b.T)[0, 0])
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 1.0, size=(40000, 3))
    rate, acceleration, out = np.zeros(3), np.zeros(3), []
    for reading in noise:
        rate, acceleration = tracking_filter_step(rate, acceleration, reading, TAU, H)
        out.append(rate)
    got = np.std(np.array(out)[1000:], axis=0)
    assert got == pytest.approx(np.full(3, expected), rel=0.05)
    assert expected < 0.4  # the gain of having it: less than 0.4 of the noise passes


def test_time_constant_is_checked():
    with pytest.raises(ValueError, match="BodyRateFilter"):
        BodyRateFilter(0.01, 0.005)
    with pytest.raises(ValueError, match="rate_filter_time_constant_s"):
        load_scenario("stationary", overrides={"nmpc.previewer.rate_filter_time_constant_s": "5"})


def test_the_previewer_reads_the_filter_only_when_asked():
    from dozer_drake.build.controller import build_controller

    assert not build_controller(load_scenario("trench")).HasSubsystemNamed("body_rate_filter")
    scenario = load_scenario("trench", overrides={
        "nmpc.previewer.rate_filter_time_constant_s": "0.1"})
    assert build_controller(scenario).HasSubsystemNamed("body_rate_filter")


def test_constant_acceleration_extrapolation_is_the_parabola():
    from dozer_drake.model.motion import extrapolate_body_pose

    pose, velocity, acceleration = np.array([1.0, -0.1, 0.02]), np.array([1.0, 0.0, -0.03]), \
        np.array([0.0, 0.5, -0.04])
    dt = np.array([0.0, 0.2, 0.44])
    got = extrapolate_body_pose(pose, velocity, dt, acceleration)
    for k, d in enumerate(dt):
        assert got[k] == pytest.approx(pose + velocity * d + 0.5 * acceleration * d * d,
                                       abs=1e-15)
    assert extrapolate_body_pose(pose, velocity, dt) == pytest.approx(
        pose + dt[:, None] * velocity)


def test_constant_acceleration_needs_the_rate_filter():
    with pytest.raises(ValueError, match="PreviewerSettings.extrapolation"):
        load_scenario("trench", overrides={"nmpc.previewer.extrapolation": "constant_acceleration"})
    scenario = load_scenario("trench", overrides={
        "nmpc.previewer.rate_filter_time_constant_s": "0.1",
        "nmpc.previewer.extrapolation": "constant_acceleration"})
    from dozer_drake.build.controller import build_controller

    controller = build_controller(scenario)
    previewer = controller.GetSubsystemByName("previewer")
    context = previewer.CreateDefaultContext()
    previewer.GetInputPort("body_pose").FixValue(context, [0.0, 0.0, 0.0])
    previewer.GetInputPort("body_velocity").FixValue(context, [1.0, 0.0, -0.02])
    previewer.GetInputPort("joint_state").FixValue(context, [0.0, 0.0])
    rate_only = previewer.GetOutputPort("horizon_end_pose").Eval(context).copy()
    previewer.GetInputPort("body_acceleration").FixValue(context, [0.0, 0.0, -0.05])
    accelerated = previewer.GetOutputPort("horizon_end_pose").Eval(context)
    horizon = scenario.nmpc.problem.prediction_horizon * scenario.nmpc.timing.sample_time_s
    assert accelerated[2] - rate_only[2] == pytest.approx(-0.05 * horizon**2 / 2, rel=1e-12)
