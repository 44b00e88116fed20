"""Sensors, delays and the spool predictor in the diagram: wiring, the dead time's timing, bit-for-
bit reproducibility, and the unchanged diagram when everything is off."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dozer_drake.diagram import build_diagram, set_initial_state
from dozer_drake.loading import with_overrides
from dozer_drake.scenario import Scenario
from dozer_drake.simulation import simulate

SENSED = {"controller": "nmpc", "sensors.enabled": True, "duration_s": 0.3}


def _names(scenario) -> set[str]:
    return {s.get_name() for s in build_diagram(scenario).GetSystems()}


def _upstream(diagram, system_name: str, port: str) -> str:
    """The name of the system whose output feeds `system_name`'s input `port`."""
    target = diagram.GetSubsystemByName(system_name).GetInputPort(port)
    for sink, source in diagram.connection_map().items():
        if sink[0].get_name() == system_name and sink[1] == target.get_index():
            return source[0].get_name()
    raise AssertionError(f"{system_name}.{port} is not connected")


def test_everything_off_builds_todays_diagram():
    names = _names(Scenario(controller="nmpc"))
    new = {"joint_sensor", "pressures_sensor", "body_pose_sensor", "body_velocity_sensor",
           "spool_sensor", "spool_predictor", "spool_echo", "delay_compensator",
           "valve_dead_time", "joint_fusion", "body_measured_state", "body_fusion",
           "body_fused_state"}
    assert not names & new
    assert "measured_state" in names


def test_sensors_sit_between_the_plant_and_every_reader():
    scenario = with_overrides(Scenario(), dict(SENSED, **{"estimator.enabled": True}))
    diagram = build_diagram(scenario)
    # The joint and the body's pose and velocity through their gyro fusion.
    assert _upstream(diagram, "previewer", "joint_state") == "joint_fusion"
    assert _upstream(diagram, "joint_fusion", "measured_state") == "joint_sensor"
    assert _upstream(diagram, "previewer", "body_pose") == "body_fused_state"
    assert _upstream(diagram, "previewer", "body_velocity") == "body_fused_state"
    assert _upstream(diagram, "body_fused_state", "u0") == "body_fusion"
    assert _upstream(diagram, "body_fusion", "measured_state") == "body_measured_state"
    assert _upstream(diagram, "body_measured_state", "u0") == "body_pose_sensor"
    assert _upstream(diagram, "body_measured_state", "u1") == "body_velocity_sensor"
    assert _upstream(diagram, "load_observer", "pressures") == "pressures_sensor"
    assert _upstream(diagram, "load_observer", "joint_state") == "joint_fusion"
    assert _upstream(diagram, "load_observer", "body_pose") == "body_fused_state"
    assert _upstream(diagram, "measured_state", "u0") == "joint_fusion"
    assert _upstream(diagram, "measured_state", "u1") == "pressures_sensor"
    # The spool is predicted from the commands, not read from the plant's valve.
    assert _upstream(diagram, "measured_state", "u2") == "spool_predictor"
    assert _upstream(diagram, "spool_predictor", "command") == "controller"
    # The metrics keep measuring the true edge.
    assert _upstream(diagram, "edge_sensor", "plant_state") == "plant"


def test_measure_spool_reads_the_valve_through_a_sensor():
    scenario = with_overrides(Scenario(), dict(SENSED, **{"sensors.measure_spool": True}))
    diagram = build_diagram(scenario)
    assert _upstream(diagram, "measured_state", "u2") == "spool_sensor"
    assert _upstream(diagram, "spool_sensor", "true") == "valve"
    assert not diagram.HasSubsystemNamed("spool_predictor")


def test_compensated_delays_are_wired_through_the_compensator_and_the_dead_time():
    scenario = with_overrides(Scenario(), dict(SENSED, **{
        "delays.measurement_s": 0.01, "delays.valve_dead_time_s": 0.02,
        "delays.compensate": True}))
    diagram = build_diagram(scenario)
    assert _upstream(diagram, "controller", "state") == "delay_compensator"
    assert _upstream(diagram, "valve", "command") == "valve_dead_time"
    assert _upstream(diagram, "spool_predictor", "command") == "valve_dead_time"
    assert _upstream(diagram, "measured_state", "u2") == "spool_echo"
    assert scenario.measurement_age_s() == pytest.approx(0.02)


def test_valve_sees_the_controllers_command_exactly_the_dead_time_later():
    """In the built diagram (the `valve_dead_time` hold of diagram._add_command_path): the
    command the valve receives switches from the controller's command of t_{k-1} to that of
    t_k at t_k + d, not before, not later. Read just before and just after each switch. The
    dead time 25 ms does not divide Ts (40 ms), so a hold with another period also fails."""
    scenario = with_overrides(Scenario(), {"controller": "nmpc",
                                           "delays.valve_dead_time_s": 0.025,
                                           "nmpc.timing.deadline_ms": ".inf"})
    ts, d = scenario.nmpc.timing.sample_time_s, scenario.delays.valve_dead_time_s
    diagram = build_diagram(scenario)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    set_initial_state(diagram, context, scenario)
    controller, valve = diagram.GetSubsystemByName("controller"), diagram.GetSubsystemByName(
        "valve")

    def sent() -> float:
        return controller.GetOutputPort("command").Eval(
            controller.GetMyContextFromRoot(context))[0]

    def received() -> float:
        return valve.GetInputPort("command").Eval(valve.GetMyContextFromRoot(context))[0]

    eps = 1e-4  # 0.1 ms either side of an event: inside the sample, far beyond rounding
    commands = []
    for k in range(8):
        simulator.AdvanceTo(k * ts + eps)
        commands.append(sent())  # the command of t_k, held until t_{k+1}
        if k > 0:
            simulator.AdvanceTo(k * ts + d - eps)
            assert received() == commands[k - 1], k
        simulator.AdvanceTo(k * ts + d + eps)
        assert received() == commands[k], k
    # The blade starts off its reference, so every sample sends another command: a hold
    # that passed the wrong one would be seen.
    assert len(set(commands)) == len(commands), commands


def test_sensed_run_is_reproducible_bit_for_bit_and_seeded():
    base = dict(SENSED, **{"delays.measurement_s": 0.01, "delays.valve_dead_time_s": 0.02,
                           "delays.compensate": True, "duration_s": 0.2,
                           # A wall-clock deadline would make a loaded machine's run differ.
                           "nmpc.timing.deadline_ms": ".inf"})
    first = simulate(with_overrides(Scenario(), base)).logs
    second = simulate(with_overrides(Scenario(), base)).logs
    other = simulate(with_overrides(Scenario(), dict(base, **{"sensors.seed": 1}))).logs
    for key in ("joint_state", "command", "sensed_pressures", "measured_state"):
        assert np.array_equal(first[key], second[key]), key
    assert not np.array_equal(first["sensed_pressures"], other["sensed_pressures"])


def test_zero_time_constants_read_the_sensors_directly():
    scenario = with_overrides(Scenario(), dict(SENSED, **{
        "sensors.fusion.joint_time_constant_s": 0.0,
        "sensors.fusion.pitch_time_constant_s": 0.0}))
    diagram = build_diagram(scenario)
    assert _upstream(diagram, "previewer", "joint_state") == "joint_sensor"
    assert _upstream(diagram, "previewer", "body_pose") == "body_pose_sensor"
    assert not diagram.HasSubsystemNamed("joint_fusion")
    assert not diagram.HasSubsystemNamed("body_fusion")
