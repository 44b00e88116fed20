"""Sensors, delays and the spool predictor in the diagram: wiring (across the machine's and the
controller's ports), the dead time's timing, bit-for-bit reproducibility, and the unchanged
diagram when everything is off."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram

from dozer_drake.build.diagram import build_diagram, find_system, set_initial_state
from dozer_drake.loading import with_overrides
from dozer_drake.scenario import Scenario
from dozer_drake.simulation import simulate

SENSED = {"controller": "nmpc", "sensors.enabled": True, "duration_s": 0.3}


def _leaf_names(diagram) -> set[str]:
    """The names of every leaf system, in the diagram's subdiagrams too."""
    names = set()
    for system in diagram.GetSystems():
        names |= _leaf_names(system) if isinstance(system, Diagram) else {system.get_name()}
    return names


def _names(scenario) -> set[str]:
    return _leaf_names(build_diagram(scenario))


def _upstream(diagram, path: str, port: str) -> str:
    """The path of the leaf system whose output feeds input `port` of the system at `path`,
    followed across the subdiagrams' exported inputs and outputs and through the systems that
    pass a signal on unchanged while it is valid."""
    names = path.split("/")
    chain = [diagram]
    for level in range(len(names)):
        chain.append(find_system(diagram, "/".join(names[:level + 1])))
    system, index, level = chain[-1], chain[-1].GetInputPort(port).get_index(), len(names) - 1

    def fed(parent):
        return next(((source, j) for (sink, i), (source, j) in parent.connection_map().items()
                     if sink.get_name() == system.get_name() and i == index), None)

    while (source := fed(chain[level])) is None:  # an input the parent exports: go up
        parent = chain[level]
        exported = [k for k in range(parent.num_input_ports())
                    if any(s.get_name() == system.get_name() and i == index
                           for s, i in parent.GetInputPortLocators(type(index)(k)))]
        assert exported, f"{path}.{port} is not connected"
        system, index, level = parent, parent.get_input_port(exported[0]).get_index(), level - 1
    source_system, j = source
    found = names[:level] + [source_system.get_name()]
    while isinstance(source_system, Diagram):  # an output the source exports: go down
        source_system, j = source_system.get_output_port_locator(j)
        found.append(source_system.get_name())
    # The controller's input monitors and its fault supervisor pass their signal through
    # (systems.input_monitor), and the command message its plan (systems.command_stamp
    # .CommandStamp): followed to what feeds them.
    through = {"fault_supervisor": "command", "command_stamp": "planned"}
    leaf = found[-1]
    if leaf.startswith("monitor_") or leaf in through:
        return _upstream(diagram, "/".join(found), through.get(leaf, "value"))
    return "/".join(found)


def test_everything_off_builds_todays_diagram():
    names = _names(Scenario(controller="nmpc"))
    new = {"joint_sensor", "pressures_sensor", "body_pose_sensor", "body_velocity_sensor",
           "spool_sensor", "spool_predictor", "spool_echo", "delay_compensator",
           "valve_dead_time", "joint_fusion", "body_measured_state", "body_fusion",
           "body_fused_state"}
    assert not names & new
    assert "measured_state" in names


def _check_wiring(diagram, wiring: dict[str, str]) -> None:
    """wiring: "path.port" of an input -> the path of the leaf system that feeds it (every
    mismatch reported at once)."""
    found = {sink: _upstream(diagram, *sink.rsplit(".", 1)) for sink in wiring}
    assert found == wiring


def test_sensors_sit_between_the_plant_and_every_reader():
    scenario = with_overrides(Scenario(), dict(SENSED, **{"estimator.enabled": True}))
    _check_wiring(build_diagram(scenario), {
        # The joint and the body's pose and velocity through their gyro fusion, which is the
        # controller's; the sensors are the machine's.
        "controller/previewer.joint_state": "controller/joint_fusion",
        "controller/joint_fusion.measured_state": "machine/joint_sensor",
        "controller/previewer.body_pose": "controller/body_fused_state",
        "controller/previewer.body_velocity": "controller/body_fused_state",
        "controller/body_fused_state.u0": "controller/body_fusion",
        "controller/body_fusion.measured_state": "controller/body_measured_state",
        "controller/body_measured_state.u0": "machine/body_pose_sensor",
        "controller/body_measured_state.u1": "machine/body_velocity_sensor",
        "controller/load_observer.pressures": "machine/pressures_sensor",
        "controller/load_observer.joint_state": "controller/joint_fusion",
        "controller/load_observer.body_pose": "controller/body_fused_state",
        # No accelerometer model: the observer reads the body's exact accelerations.
        # (BodyMotionSource is a Diagram: its TrajectorySource's demultiplexer)
        "controller/load_observer.body_acceleration": "machine/body_motion/split",
        "controller/measured_state.u0": "controller/joint_fusion",
        "controller/measured_state.u1": "machine/pressures_sensor",
        # The spool is predicted from the commands, not read from the plant's valve.
        "controller/measured_state.u2": "controller/spool_predictor",
        "controller/spool_predictor.command": "controller/nmpc",
        # The metrics keep measuring the true edge.
        "machine/edge_sensor.body_poses": "machine/plant",
    })


def test_measure_spool_reads_the_valve_through_a_sensor():
    scenario = with_overrides(Scenario(), dict(SENSED, **{"sensors.measure_spool": True}))
    diagram = build_diagram(scenario)
    _check_wiring(diagram, {"controller/measured_state.u2": "machine/spool_sensor",
                            "machine/spool_sensor.true": "machine/valve"})
    assert "spool_predictor" not in _leaf_names(diagram)


def test_compensated_delays_are_wired_through_the_compensator_and_the_dead_time():
    scenario = with_overrides(Scenario(), dict(SENSED, **{
        "delays.measurement_s": 0.01, "delays.valve_dead_time_s": 0.02,
        "delays.compensate": True}))
    _check_wiring(build_diagram(scenario), {
        "controller/nmpc.state": "controller/delay_compensator",
        # The pilot stage's dead time is the machine's, fed the controller's command across
        # the boundary through the valve driver; the spool predictor reads the controller's
        # own model of it, fed the same.
        "machine/valve.command": "machine/valve_dead_time",
        "machine/valve_dead_time.u": "machine/valve_driver",
        "machine/valve_driver.command_plan": "controller/nmpc",
        "controller/spool_predictor.command": "controller/valve_dead_time_model",
        "controller/valve_dead_time_model.u": "controller/nmpc",
        "controller/measured_state.u2": "controller/spool_echo",
    })
    assert scenario.measurement_age_s() == pytest.approx(0.02)


def test_valve_sees_the_controllers_command_exactly_the_dead_time_later():
    """In the built diagram (the machine's `valve_dead_time` hold, build.machine._pilot_stage):
    the command the valve receives switches from the controller's command of t_{k-1} to that of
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
    controller, valve = (find_system(diagram, path) for path in ("controller/nmpc",
                                                                  "machine/valve"))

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
    _check_wiring(diagram, {"controller/previewer.joint_state": "machine/joint_sensor",
                            "controller/previewer.body_pose": "machine/body_pose_sensor"})
    assert not {"joint_fusion", "body_fusion"} & _leaf_names(diagram)
