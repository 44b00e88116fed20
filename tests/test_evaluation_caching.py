"""Outputs cached on what they read: the systems read on every derivative evaluation of the plant
(the fault supervisor's command, the valve driver's spool command) give, at every evaluation of
a simulation, the value a fresh context computes from the same time, state and inputs (a cache
entry with a missing prerequisite would hand out a stale value), and their expensive parts run
once per sample, not once per derivative evaluation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from dozer_drake.fault_settings import FaultHandling
from dozer_drake.systems.input_monitor import OK, STALE, FaultSupervisor

TS = 0.04  # the controller's sample time (s)


def fresh_output(system: LeafSystem, live, port: str) -> np.ndarray:
    """The output `port` of `system` computed in a new context with live's time, state,
    parameters and input values: no cache carried over."""
    fresh = system.CreateDefaultContext()
    fresh.SetTimeStateAndParametersFrom(live)
    for i in range(system.num_input_ports()):
        input_port = system.get_input_port(i)
        if input_port.HasValue(live):
            input_port.FixValue(fresh, input_port.Eval(live))
    return system.GetOutputPort(port).Eval(fresh).copy()


class Reader(LeafSystem):
    """Integrates its input (a reader on every derivative evaluation, as the valve reads its
    command) and calls `check` at each evaluation and at publishes every period_s (a
    logger's view: at a sample time, before that instant's updates)."""

    def __init__(self, size: int, period_s: float, check):
        super().__init__()
        self._input = self.DeclareVectorInputPort("u", size)
        self.DeclareContinuousState(size)
        self._check = check
        self.DeclarePeriodicPublishEvent(period_s, 0.0, lambda context: self._check())

    def DoCalcTimeDerivatives(self, context, derivatives):
        self._check()
        derivatives.get_mutable_vector().SetFromVector(self._input.Eval(context))


class ScriptedStatus(LeafSystem):
    """An InputMonitor's status output as discrete state, updated at the samples: OK until
    invalid_from_s, STALE since then."""

    def __init__(self, invalid_from_s: float):
        super().__init__()
        self._from = invalid_from_s
        self._status = self.DeclareDiscreteState(np.array([OK, math.nan]))
        self.DeclarePeriodicDiscreteUpdateEvent(TS, 0.0, self._update)
        self.DeclareStateOutputPort("status", self._status)

    def _update(self, context, discrete_state):
        t = context.get_time()
        status = [STALE, self._from] if t >= self._from - 1e-9 else [OK, math.nan]
        discrete_state.get_mutable_vector(self._status).SetFromVector(status)


def _supervised(invalid_from_s: float, check_factory, max_step_s: float = 1e-3):
    """A FaultSupervisor (no NMPC) reading one scripted status and a sine command, its command
    read by a Reader; returns (simulator, supervisor, reader's checks list)."""
    builder = DiagramBuilder()
    supervisor = builder.AddNamedSystem("supervisor", FaultSupervisor(
        ["joint", "pressures"], FaultHandling(), TS, nmpc=False))
    status = builder.AddNamedSystem("status", ScriptedStatus(invalid_from_s))
    times = np.linspace(0.0, 1.0, 101)
    command = builder.AddNamedSystem("command", TrajectorySource(
        PiecewisePolynomial.FirstOrderHold(times, np.sin(7.0 * times)[None, :])))
    builder.Connect(status.get_output_port(), supervisor.GetInputPort("joint_status"))
    builder.Connect(command.get_output_port(), supervisor.GetInputPort("command"))
    checks = []
    reader = builder.AddNamedSystem("reader", Reader(1, TS / 4, lambda: checks.append(
        check_factory())))
    builder.Connect(supervisor.GetOutputPort("command"), reader.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_maximum_step_size(max_step_s)
    return simulator, supervisor, checks


def test_the_supervisor_outputs_equal_a_fresh_computation_at_every_evaluation():
    coast_s = FaultHandling().coast_s
    invalid_from_s = 5 * TS
    holder = {}

    def check():
        simulator, supervisor = holder["simulator"], holder["supervisor"]
        live = supervisor.GetMyContextFromRoot(simulator.get_context())
        cached = {name: supervisor.GetOutputPort(name).Eval(live).copy()
                  for name in ("command", "fault")}
        for name, value in cached.items():
            np.testing.assert_array_equal(value, fresh_output(supervisor, live, name))
        return live.get_time(), cached["fault"][2]

    simulator, supervisor, checks = _supervised(invalid_from_s, check)
    holder.update(simulator=simulator, supervisor=supervisor)
    simulator.AdvanceTo(invalid_from_s + coast_s + 3 * TS)
    times, safe = np.array(checks).T
    assert len(checks) > 1000
    # By hand: the status turns STALE at the update of invalid_from_s (a check there, before
    # the update, still sees OK), and the safe state begins at the sample coast_s later, in
    # that sample's own pre-update evaluations already (the latest sample's time decides).
    latest_sample = TS * np.floor(times / TS + 1e-9)
    expected = (times > invalid_from_s + 1e-9) & (latest_sample - invalid_from_s
                                                    >= coast_s - 1e-9)
    np.testing.assert_array_equal(safe, expected.astype(float))
    onset = TS * math.ceil((invalid_from_s + coast_s) / TS - 1e-9)  # the sample it falls on
    assert np.any(np.isclose(times, onset, atol=1e-12) & (safe == 1.0))
    assert np.any((times < onset - 1e-9) & (times > onset - TS))  # checked just before, too


def test_the_supervisor_decides_once_per_sample_not_per_derivative_evaluation(monkeypatch):
    decisions = []
    calc = FaultSupervisor._calc_decision

    def counted(self, context, value):
        decisions.append(context.get_time())
        calc(self, context, value)

    monkeypatch.setattr(FaultSupervisor, "_calc_decision", counted)
    evaluations = []
    simulator, _, _ = _supervised(5 * TS, lambda: evaluations.append(None))
    duration = 20 * TS
    simulator.AdvanceTo(duration)
    samples = round(duration / TS) + 1
    derivative_evaluations = simulator.get_integrator().get_num_derivative_evaluations()
    assert derivative_evaluations > 20 * samples
    # One decision after each sample's update (the status changed), one before the first.
    assert len(decisions) <= samples + 1


# The machine's systems read on every derivative evaluation, with the prerequisites their
# outputs declare (the valve's and the cylinders' on their state, the edge force on its input,
# the terrain's on its cached rates).
MACHINE_OUTPUTS = {"valve_driver": ("spool_command",),
                   "valve": ("spool", "opening"),
                   "hydraulics": ("joint_torque", "pressures", "piston", "cylinder_force",
                                  "supply_pressure"),
                   "edge_sensor": ("edge_position",)}
SCENARIO_OUTPUTS = {"trench_soil": {"edge_load": ("edge_force", "cut_depth")},
                    "trench_terrain": {"body_motion": ("pose", "velocity", "acceleration",
                                                       "ground")}}


@pytest.mark.parametrize("name", sorted(SCENARIO_OUTPUTS))
def test_the_machine_outputs_equal_a_fresh_computation_at_every_evaluation(name):
    """The machine of trench_soil (the soil's load read on every evaluation) and of
    trench_terrain (the body riding on the cut ground) under a command that changes at every
    sample: each output above, at every derivative evaluation and publish, equals a fresh
    context's."""
    from dozer_drake.build.lookup import find_system
    from dozer_drake.build.machine import (build_machine, connect_command_replay,
                                           set_machine_initial_state)
    from dozer_drake.loading import load_scenario

    outputs = MACHINE_OUTPUTS | SCENARIO_OUTPUTS[name]
    scenario = load_scenario(name)
    builder = DiagramBuilder()
    machine = builder.AddNamedSystem("machine", build_machine(scenario))
    times = TS * np.arange(10)
    commands = 0.6 * np.sin(np.arange(10.0))
    hold = connect_command_replay(builder, machine, times, commands)
    checked = []
    holder = {}

    def check():
        root = holder["simulator"].get_context()
        for system_name, ports in outputs.items():
            system = find_system(machine, system_name)
            live = system.GetMyContextFromRoot(root)
            for port in ports:
                cached = system.GetOutputPort(port).Eval(live).copy()
                np.testing.assert_array_equal(
                    cached, fresh_output(system, live, port),
                    err_msg=f"{system_name}.{port} at {live.get_time()}")
        checked.append(root.get_time())

    reader = builder.AddNamedSystem("reader", Reader(1, TS / 4, check))
    builder.Connect(machine.GetOutputPort("true_spool_command"), reader.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    holder["simulator"] = simulator
    context = simulator.get_mutable_context()
    set_machine_initial_state(machine, machine.GetMyMutableContextFromRoot(context), scenario)
    hold.SetVectorState(hold.GetMyMutableContextFromRoot(context), commands[:1])
    if name == "trench_terrain":  # the body bounces on its tracks (the ground is level here)
        body = find_system(machine, "body_motion")
        body_context = body.GetMyMutableContextFromRoot(context)
        body_context.SetContinuousState(body_context.get_continuous_state_vector()
                                        .CopyToVector() + [0.0, 0.05, 0.0, 0.02])
    simulator.Initialize()
    simulator.AdvanceTo(times[-1])
    assert len(checked) > 200
    # The command moved the spool and the load acted: the checks saw the machine working.
    valve = find_system(machine, "valve")
    assert abs(valve.GetOutputPort("spool").Eval(valve.GetMyContextFromRoot(context))[0]) > 0.05


def test_the_terrain_computes_its_rates_once_per_derivative_evaluation(monkeypatch):
    """The body driver reads the terrain's acceleration and the integrator its derivatives,
    both the same suspension rates: one computation per evaluation serves both."""
    from dozer_drake.build.machine import (build_machine, connect_command_replay,
                                           set_machine_initial_state)
    from dozer_drake.loading import load_scenario
    from dozer_drake.systems import terrain

    calls = []
    rates = terrain.suspension_rates

    def counted(*args):
        calls.append(None)
        return rates(*args)

    monkeypatch.setattr(terrain, "suspension_rates", counted)
    scenario = load_scenario("trench_terrain")
    builder = DiagramBuilder()
    machine = builder.AddNamedSystem("machine", build_machine(scenario))
    times = TS * np.arange(6)
    hold = connect_command_replay(builder, machine, times, 0.5 * np.sin(np.arange(6.0)))
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    set_machine_initial_state(machine, machine.GetMyMutableContextFromRoot(context), scenario)
    hold.SetVectorState(hold.GetMyMutableContextFromRoot(context), [0.0])
    simulator.AdvanceTo(times[-1])
    evaluations = simulator.get_integrator().get_num_derivative_evaluations()
    assert evaluations > 100
    # At most one per evaluation, plus the few outside the integrator (initialisation, the
    # discrete updates' reads of the acceleration at the sample times).
    assert len(calls) <= evaluations + len(times) + 5
