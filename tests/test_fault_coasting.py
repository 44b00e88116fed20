"""Coasting a faulted input (issue 21): the NMPC's state on its own model (`ModelCoaster`)
against an independent integration of the model's equations, the body pose on its rates
(`RateCoaster`) against the trapezoid by hand, the monitor passing the coasted value on, and a
joint dropout on the trench kept within 5 mm below the design, tracking on once it clears."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

import dozer_drake
from dozer_drake.analysis.metrics import compute_metrics
from dozer_drake.fault_settings import FaultHandling
from dozer_drake.loading import load_scenario
from dozer_drake.model.prediction import ModelSmoothing, PredictionModel, model_state
from dozer_drake.parameters import MachineParams
from dozer_drake.systems.input_monitor import FROZEN, NAN, OK, InputMonitor
from dozer_drake.systems.state_coaster import ModelCoaster, RateCoaster
from dozer_drake.units import PA_PER_MPA

TS = 0.04
COMMANDS = [0.3, 0.3, -0.2, 0.0, 0.5, 0.5, 0.1, -0.4, -0.4, 0.0]
"""Valve commands held over successive samples (a lowering, a stop, a raising)."""
START = np.array([0.05, 0.0, 6.0e6, 9.0e6, 0.0, 0.0])
"""[theta1, theta1_dot, p_a (Pa), p_b (Pa), x_v, x_v_dot]: both chambers between the return
and the relief pressure (the limit valves closed: classic RK4 below is not stiff there)."""


@pytest.fixture(scope="module")
def model():
    """The NMPC's model at 48 substeps per sample: its discretisation error is then far below
    the tolerances (at the shipped 6 it is 2.4e-6 rad and 8 kPa in the first sample here, a
    fourth-order error that 24 substeps take to 2.5e-8 rad)."""
    return PredictionModel(MachineParams(), TS, 48, ModelSmoothing())


def _rk4(model, x, u, duration_s, steps):
    """The model's continuous-time equations (`PredictionModel.dynamics`, eqs. 1-12) by
    classic RK4 at a step far below the model's own (independent of its exponential step)."""
    h = duration_s / steps
    for _ in range(steps):
        k1 = model.dynamics(x, u)
        k2 = model.dynamics(x + 0.5 * h * k1, u)
        k3 = model.dynamics(x + 0.5 * h * k2, u)
        k4 = model.dynamics(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


TOLERANCE = np.array([1e-7, 1e-5, 100.0, 100.0, 1e-7, 1e-5])
"""The model's exponential RK4 at 48 substeps against classic RK4 at 200 (measured: up to
1e-8 rad, 1e-6 rad/s and 42 Pa over the ten samples); a command off by one sample moves the
blade by ~1e-3 rad. 1e-7 rad is 0.3 um of edge at the arm's 3.3 m lever."""


def _check_close(coasted, expected):
    error = np.abs(coasted - expected)
    assert np.all(error <= TOLERANCE), f"error {error} above {TOLERANCE}"


def _command_source(builder):
    """COMMANDS as the NMPC's command is: sampled at each t_k and held (discrete state), so
    that at t_{k+1}, before its update, it still holds the command sent at t_k."""
    times = TS * np.arange(len(COMMANDS) + 1)
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        times, np.array([COMMANDS + [0.0]]))))
    hold = builder.AddSystem(ZeroOrderHold(TS, 1))
    builder.Connect(source.get_output_port(), hold.get_input_port())
    return hold.get_output_port()


def test_the_model_coasted_state_is_the_models_own_integration_under_the_commands_sent(model):
    # Every input coasted: the coaster reads back its own output (not algebraic: its output
    # does not read its state input), so the state follows the model alone from START.
    builder = DiagramBuilder()
    coaster = builder.AddSystem(ModelCoaster(model, TS))
    builder.Connect(_command_source(builder), coaster.GetInputPort("command"))
    builder.Connect(coaster.GetOutputPort("state"), coaster.GetInputPort("state"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = coaster.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    context.SetDiscreteState(np.concatenate([START, [0.0, 0.0, 0.0, 1.0]]))
    x = model_state(*START)
    for k, u in enumerate(COMMANDS):
        # Mid-sample (the output between samples) and at the next sample.
        for fraction in (0.5, 1.0):
            simulator.AdvanceTo(TS * (k + fraction))
            coasted = coaster.GetOutputPort("state").Eval(context)
            expected = _rk4(model, x, u, fraction * TS, round(200 * fraction))
            expected[2:4] *= PA_PER_MPA
            _check_close(coasted, expected)
        x = _rk4(model, x, u, TS, 200)
    assert abs(coasted[0] - START[0]) > 1e-3  # the blade moved: the test has something to see


@pytest.mark.parametrize("flow_gain", [None, 1.1])
def test_a_valid_reading_resets_the_coasted_state_at_each_sample(model, flow_gain):
    # A measured state read at t_k: one sample later the output is the model's prediction
    # from it, not from what the coaster predicted before; with the NMPC's estimated flow
    # gain (read at t_k), that of the model's valve flowing as much more.
    coaster = ModelCoaster(model, TS)
    context = coaster.CreateDefaultContext()
    coaster.GetInputPort("state").FixValue(context, START)
    coaster.GetInputPort("command").FixValue(context, [0.3])
    if flow_gain is not None:
        coaster.GetInputPort("flow_gain").FixValue(context, [flow_gain])
    context.SetTime(0.4)
    context.SetDiscreteState(coaster.EvalUniquePeriodicDiscreteUpdate(context))
    context.SetTime(0.4 + TS)
    expected = _rk4(model.with_flow_gain(flow_gain or 1.0), model_state(*START), 0.3, TS, 200)
    expected[2:4] *= PA_PER_MPA
    _check_close(coaster.GetOutputPort("state").Eval(context), expected)
    # Before its first sample it has nothing to coast on.
    fresh = coaster.CreateDefaultContext()
    coaster.GetInputPort("command").FixValue(fresh, [0.0])
    assert np.all(np.isnan(coaster.GetOutputPort("state").Eval(fresh)))


def test_the_body_pose_coasts_on_the_trapezoid_of_its_rates():
    # A rate linear in time: the trapezoid of each sample is exact, so the pose after n
    # samples is p0 + a t + b t^2 / 2.
    p0, a, b = np.array([1.0, -0.1, 0.02]), np.array([1.0, -0.05, 0.01]), np.array([0.0, -0.2,
                                                                                    0.3])
    builder = DiagramBuilder()
    coaster = builder.AddSystem(RateCoaster(3, TS))
    rate = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        [0.0, 1.0], np.column_stack([a, a + b]))))
    builder.Connect(rate.get_output_port(), coaster.GetInputPort("rate"))
    builder.Connect(coaster.GetOutputPort("value"), coaster.GetInputPort("value"))
    simulator = Simulator(builder.Build())
    context = coaster.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    context.SetDiscreteState(np.concatenate([p0, a, [0.0]]))
    for t in (0.5 * TS, 5 * TS, 5.5 * TS, 12 * TS):
        simulator.AdvanceTo(t)
        np.testing.assert_allclose(coaster.GetOutputPort("value").Eval(context),
                                   p0 + a * t + 0.5 * b * t**2, rtol=0, atol=1e-12)


def _invalid_monitor(coasted):
    """A joint monitor that checked a valid reading at t = 0 and a NaN at t = TS."""
    monitor = InputMonitor(2, 0.01, TS, [-1.0, -10.0], [1.0, 10.0], FaultHandling(), False,
                           rate_pair=(0, 1))
    context = monitor.CreateDefaultContext()
    monitor.GetInputPort("value").FixValue(context, [0.2, 0.5])
    monitor.GetInputPort("stamp").FixValue(context, [1.0, 0.0])
    if coasted is not None:
        monitor.GetInputPort("coasted").FixValue(context, coasted)
    monitor.initialize(context)
    context.SetDiscreteState(monitor.EvalUniquePeriodicDiscreteUpdate(context))
    monitor.GetInputPort("value").FixValue(context, [math.nan, 0.5])
    monitor.GetInputPort("stamp").FixValue(context, [5.0, TS])
    context.SetTime(TS)
    context.SetDiscreteState(monitor.EvalUniquePeriodicDiscreteUpdate(context))
    assert monitor.GetOutputPort("status").Eval(context)[0] == NAN
    return monitor.GetOutputPort("value").Eval(context)


def test_an_invalid_input_reads_the_coasted_value_or_without_one_its_last_valid_rate():
    np.testing.assert_array_equal(_invalid_monitor([0.21, 0.4]), [0.21, 0.4])
    # No coasted value (unconnected, or NaN before the coaster's first sample): the last
    # valid angle on its last valid rate, 0.2 + 0.5 TS.
    for coasted in (None, [math.nan, math.nan]):
        np.testing.assert_allclose(_invalid_monitor(coasted), [0.2 + 0.5 * TS, 0.5])


def _freeze_checks(reading_at_2ts):
    """A noisy joint's monitor (freeze checked) reading [0.2, 0.0] (at rest: no jump) at
    t = 0 and again, fresh stamps, at TS; at 2 TS `reading_at_2ts`. Returns (value read at
    TS, value read at 2 TS before that check, status after it), the coasted input fixed to
    [0.3, 0.6]."""
    settings = FaultHandling(freeze_s=2 * TS)
    monitor = InputMonitor(2, 0.01, TS, [-1.0, -10.0], [1.0, 10.0], settings, True,
                           rate_pair=(0, 1))
    context = monitor.CreateDefaultContext()
    monitor.GetInputPort("coasted").FixValue(context, [0.3, 0.6])
    value_port, stamp_port = monitor.GetInputPort("value"), monitor.GetInputPort("stamp")
    value_port.FixValue(context, [0.2, 0.0])
    stamp_port.FixValue(context, [1.0, 0.0])
    monitor.initialize(context)
    read = []
    for k, reading in ((0, [0.2, 0.0]), (1, [0.2, 0.0]), (2, reading_at_2ts)):
        context.SetTime(k * TS)
        value_port.FixValue(context, reading)
        stamp_port.FixValue(context, [1.0 + 4 * k, k * TS])
        read.append(monitor.GetOutputPort("value").Eval(context).copy())
        context.SetDiscreteState(monitor.EvalUniquePeriodicDiscreteUpdate(context))
    return read[1], read[2], monitor.GetOutputPort("status").Eval(context)


def test_a_frozen_reading_is_caught_freeze_s_after_the_check_that_first_read_it():
    # Read at 0, again at TS (not yet frozen: passed on), again at 2 TS: freeze_s after the
    # first read, so that sample already reads the coasted value.
    at_ts, at_2ts, status = _freeze_checks([0.2, 0.0])
    np.testing.assert_array_equal(at_ts, [0.2, 0.0])
    np.testing.assert_array_equal(at_2ts, [0.3, 0.6])
    assert status[0] == FROZEN
    # A reading that changed at 2 TS is valid.
    _, at_2ts, status = _freeze_checks([0.2 + 1e-6, 0.0])
    np.testing.assert_array_equal(at_2ts, [0.2 + 1e-6, 0.0])
    assert status[0] == OK


def test_a_joint_dropout_on_the_trench_is_coasted_within_5_mm_and_tracking_resumes():
    # The body drives and pitches into the trench from 2.5 s; the joint's sensor is silent
    # from 3.0 to 3.5 s (the faults study's window), shorter than coast_s: no safe state.
    scenario = load_scenario("trench", overrides={
        "duration_s": 4.0, "nmpc.timing.deadline_ms": "inf",
        "faults": "[!SensorDropout {sensor: joint, start_s: 3.0, end_s: 3.5}]"})
    assert scenario.fault_handling.coast_s > 0.5
    result = dozer_drake.simulate(scenario)
    metrics = compute_metrics(result)
    fault = result.logs["fault"]
    assert metrics["fault_kinds"].startswith("gap(joint) stale(joint)")
    assert not np.any(fault[:, 2]) and metrics["fault_outcome"] == "coasted, recovered"
    assert metrics["fault_below_design_max_m"] <= 0.005
    assert metrics["fault_resume_s"] is not None and metrics["fault_resume_s"] <= 1.0
