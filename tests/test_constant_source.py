"""ConstantSource (dozer_drake.systems.plant) and the machine's constant edge load:
a constant input's readers are computed once per run, not on every derivative evaluation."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dozer_drake.build.machine import (build_machine, edge_load_source, edge_load_trajectory,
                                       set_machine_initial_state)
from dozer_drake.scenario import EdgeLoad, Scenario, TestLaw
from dozer_drake.systems.plant import ConstantSource, EdgeForceOnBlade
from dozer_drake.systems.command_stamp import command_message


def test_the_output_is_the_value_and_follows_the_parameter():
    source = ConstantSource([1.5, -2.0])
    context = source.CreateDefaultContext()
    np.testing.assert_array_equal(source.get_output_port().Eval(context), [1.5, -2.0])
    source.set_value(context, [3.0, 4.0])  # a parameter change invalidates the output
    np.testing.assert_array_equal(source.get_output_port().Eval(context), [3.0, 4.0])


@pytest.mark.parametrize("load, constant", [
    (EdgeLoad(), True),
    (EdgeLoad(downward_force_n=2.0e4), True),  # a step at t = 0
    (EdgeLoad(downward_force_n=2.0e4, start_s=0.5, ramp_s=0.2), False),
    (EdgeLoad(downward_force_n=2.0e4, ramp_s=0.2), False),
])
def test_the_edge_load_source_plays_the_trajectory(load, constant):
    source = edge_load_source(load, 3.0)
    assert isinstance(source, ConstantSource) == constant
    trajectory = edge_load_trajectory(load, 3.0)
    context = source.CreateDefaultContext()
    for t in (0.0, 0.1, 0.55, 0.6, 1.0, 3.0):
        context.SetTime(t)
        np.testing.assert_array_equal(source.get_output_port().Eval(context),
                                      trajectory.value(t).ravel())


def test_a_constant_edge_load_is_turned_into_a_spatial_force_once_per_run(monkeypatch):
    """With Drake's ConstantVectorSource (or a TrajectorySource) EdgeForceOnBlade's Python calc
    ran at every derivative evaluation (15,653 times in the trench); now once."""
    calls = []
    calc = EdgeForceOnBlade._calc
    monkeypatch.setattr(EdgeForceOnBlade, "_calc",
                        lambda self, context, value: calls.append(1) or calc(self, context, value))
    scenario = Scenario(name="hold", controller="test_law", duration_s=0.3,
                        edge_load=EdgeLoad(downward_force_n=1.0e4),
                        test_law=TestLaw(times_s=[0.0], theta1_rad=[0.0]))
    builder = DiagramBuilder()
    machine = builder.AddNamedSystem("machine", build_machine(scenario))
    for name, value in command_message([0.0], 1, 0.0).items():
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), machine.GetInputPort(name))
    simulator = Simulator(builder.Build())
    set_machine_initial_state(machine, machine.GetMyMutableContextFromRoot(
        simulator.get_mutable_context()), scenario)
    simulator.AdvanceTo(0.3)
    assert simulator.get_integrator().get_num_derivative_evaluations() > 10
    assert len(calls) == 1
