"""SpoolValve: eq. (4) spool dynamics, command saturation, path openings and the step response."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig

from dozer_drake.model import physics
from dozer_drake.parameters import ValveParams
from dozer_drake.systems.valve import SpoolValve

WN = 2 * math.pi * 10.0
XI = 0.7


def _valve_context(state, u):
    valve = SpoolValve(ValveParams())
    context = valve.CreateDefaultContext()
    valve.set_spool(context, *state)
    valve.GetInputPort("command").FixValue(context, [u])
    return valve, context


def _rates(valve, context):
    """[x_v_dot, x_v_ddot] (1/s, 1/s^2) from the valve's derivatives (its state holds the rate
    in units of the natural frequency)."""
    return valve.EvalTimeDerivatives(context).CopyToVector() * [1.0, WN]


def test_ports_and_default_state():
    valve = SpoolValve(ValveParams())
    context = valve.CreateDefaultContext()
    assert valve.GetInputPort("command").size() == 1
    assert valve.GetOutputPort("spool").size() == 2
    assert valve.GetOutputPort("opening").size() == 4
    np.testing.assert_array_equal(context.get_continuous_state_vector().CopyToVector(), [0, 0])
    assert context.num_continuous_states() == 2


@pytest.mark.parametrize("state, u", [([0.0, 0.0], 0.5), ([0.2, -3.0], 0.4),
                                      ([-0.7, 12.0], -0.9), ([0.3, 0.0], 0.3)])
def test_derivatives_are_eq_4(state, u):
    valve, context = _valve_context(state, u)
    x_v, x_v_dot = state
    expected = [x_v_dot, -2 * XI * WN * x_v_dot - WN**2 * x_v + WN**2 * u]
    np.testing.assert_allclose(_rates(valve, context), expected,
                               rtol=1e-13, atol=1e-9)


@pytest.mark.parametrize("u, saturated", [(1.7, 1.0), (25.0, 1.0), (-3.0, -1.0), (-1.0001, -1.0)])
def test_command_saturates(u, saturated):
    state = [0.1, 0.5]
    valve, context = _valve_context(state, u)
    expected = [0.5, -2 * XI * WN * 0.5 - WN**2 * 0.1 + WN**2 * saturated]
    np.testing.assert_allclose(_rates(valve, context), expected,
                               rtol=1e-13)


@pytest.mark.parametrize("u", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_command_raises(u):
    valve, context = _valve_context([0.0, 0.0], u)
    with pytest.raises(RuntimeError, match="non-finite"):
        valve.EvalTimeDerivatives(context)


def test_spool_output_is_position_and_rate():
    valve, context = _valve_context([0.42, -1.5], 0.0)
    np.testing.assert_allclose(valve.GetOutputPort("spool").Eval(context), [0.42, -1.5],
                               rtol=1e-15)
    # The state holds the rate over the natural frequency: of order one, like x_v.
    np.testing.assert_allclose(context.get_continuous_state_vector().CopyToVector(),
                               [0.42, -1.5 / WN], rtol=1e-15)


@pytest.mark.parametrize("x_v", [-1.2, -0.6, -0.2, -0.05, 0.0, 0.12, 0.2, 0.6, 1.0])
def test_opening_output_equals_path_openings(x_v):
    valve, context = _valve_context([x_v, 0.0], 0.0)
    opening = valve.GetOutputPort("opening").Eval(context)
    np.testing.assert_array_equal(opening, physics.path_openings(ValveParams(), x_v))


def test_opening_output_by_hand():
    # x_v = 0.6: P->A = 0.25 + 0.30 * 0.5, B->T = 0.35 + 0.30 * 0.5 (linear between breakpoints).
    valve, context = _valve_context([0.6, 0.0], 0.0)
    np.testing.assert_allclose(valve.GetOutputPort("opening").Eval(context), [0.4, 0, 0, 0.5],
                               atol=1e-14)


def _analytic_step(t, u):
    wd = WN * math.sqrt(1 - XI**2)
    return u * (1 - np.exp(-XI * WN * t) * (np.cos(wd * t)
                                           + XI / math.sqrt(1 - XI**2) * np.sin(wd * t)))


def test_step_response_matches_second_order_closed_form():
    u = 0.5
    valve = SpoolValve(ValveParams())
    simulator = Simulator(valve)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta5", accuracy=1e-10,
                                         max_step_size=1e-3, use_error_control=True), simulator)
    context = simulator.get_mutable_context()
    valve.GetInputPort("command").FixValue(context, [u])
    simulator.Initialize()
    times = np.arange(1, 2501) * 1e-4  # 0.25 s, five time constants of the envelope
    x, x_dot = [], []
    for t in times:
        simulator.AdvanceTo(t)
        state = valve.GetOutputPort("spool").Eval(context)
        x.append(state[0])
        x_dot.append(state[1])
    x, x_dot = np.array(x), np.array(x_dot)
    np.testing.assert_allclose(x, _analytic_step(times, u), rtol=0, atol=1e-4)

    # Overshoot and peak time of an underdamped second-order system.
    overshoot_expected = math.exp(-XI * math.pi / math.sqrt(1 - XI**2))  # 4.6 % at xi = 0.7
    peak_time_expected = math.pi / (WN * math.sqrt(1 - XI**2))
    assert (x.max() - u) / u == pytest.approx(overshoot_expected, rel=1e-3)
    # Peak where the rate crosses zero (first sign change), linearly interpolated.
    k = int(np.nonzero((x_dot[:-1] > 0) & (x_dot[1:] <= 0))[0][0])
    t_peak = times[k] + (times[k + 1] - times[k]) * x_dot[k] / (x_dot[k] - x_dot[k + 1])
    assert t_peak == pytest.approx(peak_time_expected, abs=1e-5)
    # Settles on the command.
    assert x[-1] == pytest.approx(u, abs=1e-4)
