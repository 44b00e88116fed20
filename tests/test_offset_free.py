"""The valve's flow gain estimate (model.flow_gain, systems.flow_gain_observer) and the NMPC
with it (offset-free tracking under a flow mismatch)."""

import dataclasses
import math

import numpy as np
import pytest

from dozer_drake.loading import load_scenario
from dozer_drake.model import flow_gain, physics
from dozer_drake.model.backends import make_prediction_model
from dozer_drake.model.prediction import model_state
from dozer_drake.nmpc_settings import Nmpc, PredictionModelSettings, TimingSettings
from dozer_drake.parameters import MachineParams
from dozer_drake.systems.flow_gain_observer import FlowGainObserver
from dozer_drake.systems.nmpc import NmpcController

P = MachineParams()
SMOOTHING_PA = 0.2e6
H = 0.01


def test_received_flows_invert_the_continuity_equations():
    """Flows -> pressure rates (eqs. 9-10, physics) -> flows, at a state with both limit valves
    closed and one with chamber A's make-up valve open."""
    for theta, theta_dot, p_a, p_b in ((0.02, -0.03, 6.0e6, 12.0e6), (-0.05, 0.05, 0.25e6, 4e6)):
        x = physics.piston_position(P.arm, P.cylinder, theta)
        x_dot = physics.moment_arm(P.arm, theta) * theta_dot
        q_a, q_b = 4.0e-4, -3.0e-4
        rate_a, rate_b = physics.chamber_pressure_rates(P.cylinder, q_a, q_b, x, x_dot, p_a, p_b,
                                                        SMOOTHING_PA)
        got = flow_gain.received_valve_flows(P.arm, P.cylinder, theta, theta_dot, p_a, p_b,
                                             rate_a, rate_b, SMOOTHING_PA)
        assert got == pytest.approx((q_a, q_b), rel=1e-10)


def test_scaled_valve_scales_the_predicted_flows_and_nothing_else():
    openings = physics.path_openings(P.valve, 0.4)
    base = physics.valve_flows(P.valve, P.cylinder, openings, 5e6, 10e6)
    scaled = physics.valve_flows(flow_gain.scaled_valve(P.valve, 1.2), P.cylinder, openings,
                                 5e6, 10e6)
    assert np.array(scaled) == pytest.approx(1.2 * np.array(base), rel=1e-14)
    model = make_prediction_model(P, 0.04, PredictionModelSettings(backend="numpy"))
    assert model.with_flow_gain(1.0) is model
    assert model.with_flow_gain(1.2).constants.valve.rated_flow_m3_s == pytest.approx(
        1.2 * P.valve.rated_flow_m3_s)
    assert model.constants.valve.rated_flow_m3_s == P.valve.rated_flow_m3_s  # untouched


def test_usable_chamber_excludes_the_limit_valves_pressures():
    c = P.cylinder
    assert not flow_gain.usable_chamber(c, c.return_pressure_pa + 0.4e6, 0.5e6)
    assert flow_gain.usable_chamber(c, c.return_pressure_pa + 0.6e6, 0.5e6)
    assert not flow_gain.usable_chamber(c, c.relief_pressure_pa - 0.4e6, 0.5e6)


def _plant_sequence(gain, steps, x_v=0.45, theta_dot=-0.02):
    """Measured states [theta, theta_dot, p_a, p_b, x_v, 0] every H whose pressures follow
    eqs. (9)-(10) at each interval's midpoint for a valve `gain` times the model's (solved by
    fixed-point iteration: the midpoint depends on the next pressures)."""
    plant_valve = flow_gain.scaled_valve(P.valve, gain)
    state = np.array([0.0, theta_dot, 6.0e6, 9.0e6, x_v, 0.0])
    states = [state.copy()]
    for _ in range(steps):
        nxt = state.copy()
        nxt[0] = state[0] + H * theta_dot
        for _ in range(60):
            mid = 0.5 * (state + nxt)
            x = physics.piston_position(P.arm, P.cylinder, mid[0])
            x_dot = physics.moment_arm(P.arm, mid[0]) * theta_dot
            q = flow_gain.predicted_valve_flows(plant_valve, P.cylinder, x_v, mid[2], mid[3])
            rates = physics.chamber_pressure_rates(P.cylinder, *q, x, x_dot, mid[2], mid[3],
                                                   SMOOTHING_PA)
            nxt[2:4] = state[2:4] + H * np.array(rates)
        states.append(nxt)
        state = nxt
    return np.array(states)


def test_estimate_converges_to_an_injected_gain_as_the_least_squares_says():
    """A plant valve 1.15 times the model's (nothing else differs): each interval's y_i is
    1.15 phi_i, so the estimate is (1.15 S + w) / (S + w) with S = sum decay^(N-i) h phi_i^2
    (computed here from the model's predicted flows) and w the prior's weight."""
    gain, tau, prior = 1.15, 0.5, 1e-4
    observer = FlowGainObserver(P, H, tau, prior, (0.5, 2.0), 0.5e6, SMOOTHING_PA)
    context = observer.CreateDefaultContext()
    port = observer.GetInputPort("measured_state")
    states = _plant_sequence(gain, 120)
    decay, s = math.exp(-H / tau), 0.0
    for k, state in enumerate(states):
        port.FixValue(context, state)
        context.SetDiscreteState(observer.EvalUniquePeriodicDiscreteUpdate(context).value())
        if k > 0:
            mid = 0.5 * (states[k - 1] + state)
            phis = flow_gain.predicted_valve_flows(P.valve, P.cylinder, mid[4], mid[2], mid[3])
            s = decay * s + H * sum(phi * phi for phi in phis)
    w = prior**2 * tau
    expected = (gain * s + w) / (s + w)
    got = observer.GetOutputPort("flow_gain").Eval(context)[0]
    assert got == pytest.approx(expected, rel=1e-9)
    assert abs(got - gain) < 0.02 * (gain - 1.0)  # converged: the prior pulls under 2 %


def test_estimate_holds_without_flow_and_starts_at_one():
    observer = FlowGainObserver(P, H, 3.0, 1e-4, (0.5, 2.0), 0.5e6, SMOOTHING_PA)
    context = observer.CreateDefaultContext()
    assert observer.GetOutputPort("flow_gain").Eval(context)[0] == 1.0
    # Valve centred (inside the deadband: no flow predicted), pressures constant.
    observer.GetInputPort("measured_state").FixValue(context, [0.0, 0.0, 6e6, 9e6, 0.0, 0.0])
    for _ in range(50):
        context.SetDiscreteState(observer.EvalUniquePeriodicDiscreteUpdate(context).value())
    assert observer.GetOutputPort("flow_gain").Eval(context)[0] == 1.0


def test_gain_estimate_is_clipped_to_its_range():
    assert flow_gain.gain_estimate(1.0, 5.0, 0.0, 0.5, 2.0) == 2.0
    assert flow_gain.gain_estimate(1.0, 0.1, 0.0, 0.5, 2.0) == 0.5
    assert flow_gain.gain_estimate(2.0, 2.4, 0.0, 0.5, 2.0) == pytest.approx(1.2)


def _ramp_error(plant_gain, model_gain_given, steps=45):
    """The NMPC (no deadline) on a plant that is its own model with the valve `plant_gain`
    times the model's, tracking a ramp: the joint error theta - theta_ref (rad) at each
    sample, the model given `model_gain_given` as its flow gain."""
    settings = Nmpc(timing=TimingSettings(deadline_ms=math.inf))
    ts = settings.timing.sample_time_s
    controller = NmpcController(P, settings, physics.joint_range(P.arm, P.cylinder))
    plant = make_prediction_model(P, ts, PredictionModelSettings(backend="numpy", substeps=12)
                                  ).with_flow_gain(plant_gain)
    p_a, p_b = physics.holding_pressures(P.arm, P.cylinder, 0.0, 2.0e6)
    x = model_state(0.0, 0.0, p_a, p_b, 0.0, 0.0)
    rate = -0.02  # rad/s, a lowering ramp
    plan = np.zeros(settings.problem.control_horizon)
    errors = []
    for k in range(steps):
        t = k * ts
        reference = rate * (t + ts * np.arange(1, settings.problem.prediction_horizon + 1))
        measured = x.copy()
        measured[2:4] *= 1e6
        plan, _ = controller.solve(t, measured, reference, 0.0, plan, flow_gain=model_gain_given)
        x = plant.step(x, plan[0])
        errors.append(x[0] - rate * (t + ts))
    return np.array(errors)


def test_the_flow_gain_removes_the_ramp_offset_of_a_flow_mismatch():
    """A valve 1.25 times the model's: the NMPC leaves a steady ramp error; given the true
    gain (what the observer converges to) it tracks as on a matched plant."""
    matched = _ramp_error(1.0, 1.0)
    mismatched = _ramp_error(1.25, 1.0)
    given = _ramp_error(1.25, 1.25)
    late = slice(-15, None)
    offset = np.mean(mismatched[late]) - np.mean(matched[late])
    assert abs(offset) > 1e-5  # 0.03 mm at the edge's 3.3 m lever: a real offset
    assert abs(np.mean(given[late]) - np.mean(matched[late])) < 0.05 * abs(offset)


def test_flow_gain_is_refused_with_a_peer_solver():
    with pytest.raises(ValueError, match="FlowGainEstimator.enabled"):
        load_scenario("stationary", overrides={"estimator.flow_gain.enabled": "true"},
                      solver="casadi-ipopt")


def test_flow_gain_settings_are_checked():
    with pytest.raises(ValueError, match="FlowGainEstimator.gain_range"):
        load_scenario("stationary", overrides={"estimator.flow_gain.gain_range": "[1.2, 2.0]"})
    with pytest.raises(ValueError, match="FlowGainEstimator.time_constant_s"):
        load_scenario("stationary", overrides={"estimator.flow_gain.time_constant_s": "0"})


def test_the_default_scenario_has_no_flow_gain_observer():
    from dozer_drake.build.controller import build_controller

    scenario = load_scenario("stationary")
    assert not scenario.estimator.flow_gain.enabled
    assert not build_controller(scenario).HasSubsystemNamed("flow_gain_observer")
    enabled = dataclasses.replace(scenario, estimator=dataclasses.replace(
        scenario.estimator, flow_gain=dataclasses.replace(scenario.estimator.flow_gain,
                                                          enabled=True)))
    assert build_controller(enabled).HasSubsystemNamed("flow_gain_observer")
