"""The machine: the dozer's side of the bus (body motion, MultibodyPlant, valve with its pilot
stage, cylinders, edge load, sensors), as one Diagram with a port boundary (`build_machine`).

The controller (`build.controller`) reads what the machine's sensors deliver and sends the valve
command; `build.diagram.build_diagram` wires the two, and each builds and simulates alone.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (ConstantVectorSource, MatrixGain, Multiplexer,
                                        TrajectorySource, ZeroOrderHold)
from pydrake.trajectories import PiecewisePolynomial

from dozer_drake.build.lookup import find_system
from dozer_drake.build.world_sensing import add_world_sensors
from dozer_drake.build.scenario_physics import (
    body_path,
    check_physics,
    command_plan_length,
    initial_conditions,
    original_ground,
)
from dozer_drake.model import physics
from dozer_drake.scenario import EdgeLoad, Scenario
from dozer_drake.systems.body_motion import BodyMotionSource
from dozer_drake.systems.command_stamp import MESSAGE_PORTS, CommandStamp
from dozer_drake.systems.hydraulics import CylinderHydraulics
from dozer_drake.systems.plant import (
    BladeEdgeSensor,
    ConstantSource,
    EdgeForceOnBlade,
    EdgeForceToGeneralized,
    add_dozer_plant,
    body_drive,
    check_plant_matches,
    position_indices,
    set_arm_mass_properties,
    velocity_indices,
)
from dozer_drake.systems.sensors import make_sensors
from dozer_drake.systems.soil import SoilCuttingLoad
from dozer_drake.systems.terrain import TerrainBodyMotion
from dozer_drake.systems.valve import SpoolValve
from dozer_drake.systems.valve_driver import ValveDriver

SENSED_SIGNALS = ("joint", "pressures", "body_pose", "body_velocity", "spool")
"""The machine's outputs that a controller may read, each through its SampledSensor
("<name>_sensor") with sensors.enabled, exact otherwise; "spool" only when
`SensorParams.reads_spool`."""


COMMAND_INPUTS = MESSAGE_PORTS
"""The machine's input ports: a controller's outputs of these names (`build_controller`)."""


def _selector(rows: list[int], size: int) -> np.ndarray:
    selection = np.zeros((len(rows), size))
    selection[np.arange(len(rows)), rows] = 1.0
    return selection


def body_motion_source(scenario: Scenario) -> BodyMotionSource | TerrainBodyMotion:
    """The body-motion system: knots (BodyMotionSource) or the cut ground (TerrainBodyMotion)."""
    motion = scenario.body_motion
    if motion.terrain.enabled:
        grid, heights = original_ground(scenario)
        tracks = scenario.plant.undercarriage
        return TerrainBodyMotion(grid, heights, tracks.track_length_m, motion.speed_m_s,
                                 motion.x_m[0], 2 * np.pi * tracks.frequency_hz, tracks.damping)
    return BodyMotionSource(body_path(motion))


def edge_load_trajectory(load: EdgeLoad, duration_s: float) -> PiecewisePolynomial:
    """[f_x, f_z] on the edge over time: zero, then a linear ramp to -downward_force_n."""
    ramp = max(load.ramp_s, 1e-6)
    end = max(duration_s, load.start_s + ramp) + 1.0
    if load.start_s == 0.0 and load.ramp_s == 0.0:  # acting from the start
        times, forces = [0.0, end], [-1.0, -1.0]
    elif load.start_s == 0.0:
        times, forces = [0.0, ramp, end], [0.0, -1.0, -1.0]
    else:
        times, forces = [0.0, load.start_s, load.start_s + ramp, end], [0.0, 0.0, -1.0, -1.0]
    values = np.vstack([np.zeros(len(times)), load.downward_force_n * np.array(forces)])
    return PiecewisePolynomial.FirstOrderHold(times, values)


def edge_load_source(load: EdgeLoad, duration_s: float) -> LeafSystem:
    """The edge load's source (output "y0"): `edge_load_trajectory` played by a
    TrajectorySource, or a `ConstantSource` when the load does not change (no load, or a step
    at t = 0), so that what reads it (the plant's applied spatial force, a Python system) is
    computed once per run, not once per derivative evaluation."""
    trajectory = edge_load_trajectory(load, duration_s)
    if load.downward_force_n == 0.0 or (load.start_s == 0.0 and load.ramp_s == 0.0):
        return ConstantSource(trajectory.value(0.0)[:, 0])
    return TrajectorySource(trajectory)


def connect_command_replay(builder: DiagramBuilder, machine: Diagram, times: np.ndarray,
                           commands: np.ndarray) -> ZeroOrderHold:
    """Feeds `machine` (a subsystem of `builder`) a command sequence as a controller would send
    it: commands[k] from times[k] on (held by a ZeroOrderHold of the sample period, returned so
    that its state can be set), each in a message of its own (the command repeated as the
    machine's plan, `CommandStamp`: a fresh stamp [k + 1, times[k]], so the valve driver's
    watchdog never trips) with no reference (its band off). times: uniform sample times from 0.
    """
    times, commands = np.asarray(times, float), np.asarray(commands, float)
    period = float(times[1] - times[0])
    breaks = np.append(times, times[-1] + period)
    held = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        breaks, np.append(commands, commands[-1])[None, :])))
    hold = builder.AddSystem(ZeroOrderHold(period, 1))
    builder.Connect(held.get_output_port(), hold.get_input_port())
    size = machine.GetInputPort("command_plan").size()
    plan = builder.AddSystem(MatrixGain(np.ones((size, 1))))
    builder.Connect(hold.get_output_port(), plan.get_input_port())
    stamp = builder.AddSystem(CommandStamp(period, size))
    builder.Connect(plan.get_output_port(), stamp.GetInputPort("planned"))
    no_fault = builder.AddSystem(ConstantVectorSource(np.zeros(4)))
    builder.Connect(no_fault.get_output_port(), stamp.GetInputPort("fault"))
    no_reference = builder.AddSystem(ConstantVectorSource([np.nan, 0.0]))
    builder.Connect(no_reference.get_output_port(), stamp.GetInputPort("reference"))
    for name in MESSAGE_PORTS:
        builder.Connect(stamp.GetOutputPort(name), machine.GetInputPort(name))
    return hold


def build_machine(scenario: Scenario, meshcat: Meshcat | None = None) -> Diagram:
    """The machine as a Diagram named "machine": body-motion source, plant with prescribed body
    motion, the valve behind its pilot stage, cylinder hydraulics, edge load, and (with
    scenario.sensors.enabled) the SampledSensors. With a Meshcat, a MeshcatVisualizer
    ("meshcat_visualizer") shows the plant live. The scenario's physics is checked first
    (`build.scenario_physics.check_physics`).

    Input ports (`COMMAND_INPUTS`: one command message), read by the valve driver
    ("valve_driver", `ValveDriver`: the element for now of the newest valid plan while
    messages come, else centre; see scenario.valve_driver):
      command_plan: the controller's plan [u_0, ..., u_{n-1}] (normalised, [-1, 1] after the
        valve's saturation; n = `command_plan_length`), u_j for the sample time stamp + j Ts.
        The pilot stage passes the driver's command to the spool delays.valve_dead_time_s
        later: the pilot stage latches each command that long after it was sent, and the
        controller sends one every nmpc.timing.sample_time_s (a ZeroOrderHold
        "valve_dead_time" of that period offset by the dead time: exactly a delay of the held
        command).
      command_stamp: [sequence, sent time (s)] of that message.
      command_reference: [theta1_ref (rad), ...] the controller tracked when it sent it.
      command_checksum: its CRC-32 (`systems.command_stamp.command_checksum`).
    Output ports a controller reads (`SENSED_SIGNALS`; through the sensors, sampled, noisy and
    delayed, with sensors.enabled; the exact signals otherwise):
      joint: [theta1 (rad), theta1_dot (rad/s)].
      pressures: chamber pressures [p_a, p_b] (Pa).
      body_pose: the body's [x (m), z (m), pitch (rad)] in the world.
      body_velocity: [x_dot (m/s), z_dot (m/s), pitch_dot (rad/s)].
      spool: [x_v (normalised), x_v_dot (1/s)]; only when `SensorParams.reads_spool`.
      laser, gnss_blade, gnss_cab: the world sensors' time-stamped messages, each when
        scenario.sensing.suite names it (`build.world_sensing.add_world_sensors`).
      vertical_acceleration: the chassis IMU's vertical acceleration [z_ddot] (m/s^2),
        sampled, noisy and delayed (sensing.accelerometer), when the EKF reads it
        (`Sensing.reads_acceleration`).
      body_acceleration: [x_ddot (m/s^2), z_ddot (m/s^2), pitch_ddot (rad/s^2)], exact (no
        accelerometer model).
      ground: the cut ground's heights on the terrain's grid (m), exact; only with
        body_motion.terrain.enabled.
    Truth output ports (for the loggers and the metrics; no controller reads them):
      true_joint_state: [theta1 (rad), theta1_dot (rad/s)] of the plant.
      true_pressures: [p_a, p_b] (Pa).
      true_piston: [x_p (m from full retraction), x_p_dot (m/s)].
      true_spool: [x_v, x_v_dot (1/s)].
      true_body_pose: [x (m), z (m), pitch (rad)] of the plant's body.
      true_edge_position: [x, z] of the blade edge in the world (m): what the metrics measure.
      true_edge_force: [f_x, f_z] on the edge (N).
      true_edge_generalized_force: that force as generalized forces (N or N m per velocity).
      true_supply_pressure: the supply pressure at the valve (Pa).
      true_spool_command: the valve driver's command to the pilot stage (normalised).
      true_plan_element: which element of the newest valid plan the valve driver plays
        (`ValveDriver`'s plan_element: -1 none, 0 a message every sample).
      true_cut_depth: the edge's depth below the original ground (m); only with soil.enabled.
    """
    check_physics(scenario)
    params = scenario.plant
    builder = DiagramBuilder()
    plant, scene_graph = add_dozer_plant(builder, body_drives=True)
    # The arm's mass properties are Context parameters (set_machine_initial_state sets them):
    # checked here on a context that has them, the geometry against the model file.
    arm_context = plant.CreateDefaultContext()
    set_arm_mass_properties(plant, arm_context, params.arm)
    check_plant_matches(plant, params.arm, arm_context)
    nq, nv, nx = plant.num_positions(), plant.num_velocities(), plant.num_multibody_states()
    body_q, arm_q = position_indices(plant)
    _, arm_v = velocity_indices(plant)

    add = builder.AddNamedSystem
    body_motion = add("body_motion", body_motion_source(scenario))
    body_driver = add("body_driver", body_drive(plant, arm_context))
    valve = add("valve", SpoolValve(params.valve))
    hydraulics = add("hydraulics", CylinderHydraulics(params))
    edge_sensor = add("edge_sensor", BladeEdgeSensor(plant))
    edge_force = add("edge_force_to_generalized", EdgeForceToGeneralized(plant))
    edge_spatial_force = add("edge_force_on_blade", EdgeForceOnBlade(plant))
    joint_state = add("joint_state", MatrixGain(_selector([arm_q, nq + arm_v], nx)))
    body_pose = add("body_pose", MatrixGain(_selector(body_q, nx)))
    torque_to_generalized = add("hydraulic_torque_map", MatrixGain(_selector([arm_v], nv).T))

    state = plant.get_state_output_port()
    for consumer in (joint_state, body_pose):
        builder.Connect(state, consumer.get_input_port())
    for consumer in (body_driver, edge_force):
        builder.Connect(state, consumer.GetInputPort("plant_state"))
    builder.Connect(plant.get_body_poses_output_port(), edge_sensor.GetInputPort("body_poses"))
    if isinstance(body_motion, TerrainBodyMotion):
        builder.Connect(edge_sensor.GetOutputPort("edge_position"),
                        body_motion.GetInputPort("edge_position"))
    builder.Connect(valve.GetOutputPort("opening"), hydraulics.GetInputPort("opening"))
    builder.Connect(joint_state.get_output_port(), hydraulics.GetInputPort("joint_state"))
    builder.Connect(hydraulics.GetOutputPort("joint_torque"),
                    torque_to_generalized.get_input_port())
    if scenario.soil.enabled:
        edge_load = add("edge_load", SoilCuttingLoad(scenario.soil, scenario.ground))
        builder.Connect(edge_sensor.GetOutputPort("edge_position"),
                        edge_load.GetInputPort("edge_position"))
        builder.Connect(body_motion.GetOutputPort("velocity"),
                        edge_load.GetInputPort("body_velocity"))
        edge_load_force = edge_load.GetOutputPort("edge_force")
    else:
        edge_load = add("edge_load", edge_load_source(scenario.edge_load, scenario.duration_s))
        edge_load_force = edge_load.get_output_port()
    # The plant applies the edge load itself (a spatial force): EdgeForceToGeneralized's J^T F
    # is only read by the logs and the initial state, off the derivative evaluations.
    for consumer in (edge_force, edge_spatial_force):
        builder.Connect(edge_load_force, consumer.GetInputPort("edge_force"))
    builder.Connect(edge_spatial_force.GetOutputPort("spatial_force"),
                    plant.get_applied_spatial_force_input_port())
    if body_motion.HasOutputPort("state"):
        desired = body_motion.GetOutputPort("state")
    else:  # TerrainBodyMotion's three outputs
        stack = add("body_motion_state", Multiplexer([3, 3, 3]))
        for i, name in enumerate(("pose", "velocity", "acceleration")):
            builder.Connect(body_motion.GetOutputPort(name), stack.get_input_port(i))
        desired = stack.get_output_port()
    builder.Connect(desired, body_driver.GetInputPort("desired_state"))
    builder.Connect(body_driver.GetOutputPort("actuation"), plant.get_actuation_input_port())
    builder.Connect(torque_to_generalized.get_output_port(),
                    plant.get_applied_generalized_force_input_port())

    driver = add("valve_driver", ValveDriver(scenario.valve_driver, params,
                                             scenario.nmpc.timing.sample_time_s,
                                             command_plan_length(scenario)))
    builder.Connect(joint_state.get_output_port(), driver.GetInputPort("joint_state"))
    builder.Connect(body_pose.get_output_port(), driver.GetInputPort("body_pose"))
    builder.Connect(driver.GetOutputPort("spool_command"),
                    _pilot_stage(builder, scenario, valve))
    for name in COMMAND_INPUTS:
        builder.ExportInput(driver.GetInputPort(name), name)
    sensed = _add_sensors(builder, scenario, {
        "joint": joint_state.get_output_port(),
        "pressures": hydraulics.GetOutputPort("pressures"),
        "body_pose": body_motion.GetOutputPort("pose"),
        "body_velocity": body_motion.GetOutputPort("velocity"),
        "spool": valve.GetOutputPort("spool")})
    sensed |= add_world_sensors(builder, scenario, body_pose.get_output_port(),
                                joint_state.get_output_port(),
                                body_motion.GetOutputPort("acceleration"))
    for name, port in sensed.items():
        builder.ExportOutput(port, name)
    builder.ExportOutput(body_motion.GetOutputPort("acceleration"), "body_acceleration")
    if isinstance(body_motion, TerrainBodyMotion):
        builder.ExportOutput(body_motion.GetOutputPort("ground"), "ground")
    truth = {"joint_state": joint_state.get_output_port(),
             "pressures": hydraulics.GetOutputPort("pressures"),
             "piston": hydraulics.GetOutputPort("piston"),
             "spool": valve.GetOutputPort("spool"),
             "body_pose": body_pose.get_output_port(),
             "edge_position": edge_sensor.GetOutputPort("edge_position"),
             "edge_force": edge_load.GetOutputPort(
                 "edge_force" if scenario.soil.enabled else "y0"),
             "edge_generalized_force": edge_force.GetOutputPort("generalized_force"),
             "supply_pressure": hydraulics.GetOutputPort("supply_pressure"),
             "spool_command": driver.GetOutputPort("spool_command"),
             "plan_element": driver.GetOutputPort("plan_element")}
    if scenario.soil.enabled:
        truth["cut_depth"] = edge_load.GetOutputPort("cut_depth")
    for name, port in truth.items():
        builder.ExportOutput(port, f"true_{name}")

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat).set_name("meshcat_visualizer")
    machine = builder.Build()
    machine.set_name("machine")
    return machine


def _pilot_stage(builder: DiagramBuilder, scenario: Scenario, valve):
    """The input port the valve command enters by: the valve's own, or that of the pilot
    stage's dead time (a zero-order hold sampling the held command d after each of the
    controller's samples: exactly a delay d < Ts of a held signal)."""
    dead_time = scenario.delays.valve_dead_time_s
    if dead_time == 0:
        return valve.GetInputPort("command")
    hold = builder.AddNamedSystem("valve_dead_time", ZeroOrderHold(
        scenario.nmpc.timing.sample_time_s, 1, dead_time))
    builder.Connect(hold.get_output_port(), valve.GetInputPort("command"))
    return hold.get_input_port()


def _add_sensors(builder: DiagramBuilder, scenario: Scenario, true_ports: dict) -> dict:
    """The `SENSED_SIGNALS` by name: with scenario.sensors.enabled the outputs of SampledSensors
    ("<name>_sensor") on the plant's signals, else the plant's signals themselves. "spool" only
    when `SensorParams.reads_spool` (otherwise the controller predicts it)."""
    sensors = scenario.sensors
    if not sensors.enabled:
        return dict(true_ports)
    measured = {}
    for name, sensor in make_sensors(sensors, scenario.measurement_delay_steps(),
                                     scenario.plant.valve.natural_frequency_rad_s).items():
        builder.AddNamedSystem(f"{name}_sensor", sensor)
        builder.Connect(true_ports[name], sensor.get_input_port())
        measured[name] = sensor.get_output_port()
    return measured


def set_machine_initial_state(machine: Diagram, context: Context, scenario: Scenario) -> None:
    """The scenario's initial conditions (`build.scenario_physics.initial_conditions`) in the
    machine's context (its own root context when built alone, or its subcontext of a larger
    diagram's): the body on its pose and rates at t = 0, joint 1 at rest at its initial angle,
    the arm's mass properties (`set_arm_mass_properties`), the valve centred, chamber pressures that hold the blade still there, and the sensors
    reading that state before their first samples."""
    initial = initial_conditions(scenario)

    def system_and_context(name):
        system = find_system(machine, name)
        return system, machine.GetMutableSubsystemContext(system, context)

    plant, plant_context = system_and_context("plant")
    body_q, arm_q = position_indices(plant)
    body_v, arm_v = velocity_indices(plant)
    source, source_context = system_and_context("body_motion")
    if isinstance(source, TerrainBodyMotion):
        source.initialize(source_context, initial.body_pose, initial.body_velocity,
                          initial.edge_position)
    q = np.zeros(plant.num_positions())
    v = np.zeros(plant.num_velocities())
    q[body_q] = initial.body_pose
    v[body_v] = initial.body_velocity
    q[arm_q] = initial.theta1_rad
    plant.SetPositionsAndVelocities(plant_context, np.concatenate([q, v]))
    params = scenario.plant
    set_arm_mass_properties(plant, plant_context, params.arm)
    # The pressures hold the blade against gravity and whatever load acts on the edge at t = 0.
    edge_load, edge_load_context = system_and_context("edge_force_to_generalized")
    load_torque = edge_load.GetOutputPort("generalized_force").Eval(edge_load_context)[arm_v]
    p_a, p_b = physics.holding_pressures(params.arm, params.cylinder, initial.theta1_rad,
                                         scenario.initial_pressure_a_pa,
                                         body_pitch=initial.body_pose[2],
                                         applied_torque=load_torque)
    hydraulics, hydraulics_context = system_and_context("hydraulics")
    hydraulics.set_pressures(hydraulics_context, p_a, p_b)
    for name in SENSED_SIGNALS + ("vertical_acceleration",):
        if machine.HasSubsystemNamed(f"{name}_sensor"):
            sensor, sensor_context = system_and_context(f"{name}_sensor")
            sensor.initialize(sensor_context)
