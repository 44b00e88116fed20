"""The one factory that builds the dozer's system diagram from a scenario."""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    Demultiplexer,
    LogVectorOutput,
    MatrixGain,
    Multiplexer,
    TrajectorySource,
    ZeroOrderHold,
)
from pydrake.trajectories import PiecewisePolynomial

from dozer_drake.build.scenario_physics import (body_path, check_physics, controller_params,
                                                desired_elevation, initial_conditions,
                                                original_ground)
from dozer_drake.model import physics
from dozer_drake.scenario import EdgeLoad, Scenario, TestLaw
from dozer_drake.systems.body_motion import BodyMotionSource
from dozer_drake.systems.delay_compensator import DelayCompensator
from dozer_drake.systems.hydraulics import CylinderHydraulics
from dozer_drake.systems.load_observer import LoadObserver
from dozer_drake.systems.nmpc import NmpcController
from dozer_drake.systems.plant import (
    BladeEdgeSensor,
    EdgeForceToGeneralized,
    PrescribedBodyMotion,
    add_dozer_plant,
    check_plant_matches,
    position_indices,
    velocity_indices,
)
from dozer_drake.systems.previewer import ReferencePreviewer
from dozer_drake.systems.measurement_filter import ComplementaryFilter
from dozer_drake.systems.sensors import STREAMS, SampledSensor, make_sensors
from dozer_drake.systems.soil import SoilCuttingLoad
from dozer_drake.systems.terrain import TerrainBodyMotion, TerrainPreviewer
from dozer_drake.systems.test_law import JointPdValveLaw
from dozer_drake.systems.valve import SpoolValve

# Logged signals: logger name -> (subsystem, output port). Sampled every scenario.log_period_s.
LOGGED_OUTPUTS = {
    "joint_state": ("joint_state", "y0"),
    "pressures": ("hydraulics", "pressures"),
    "piston": ("hydraulics", "piston"),
    "spool": ("valve", "spool"),
    "command": ("controller", "command"),
    "body_pose": ("body_pose", "y0"),
    "edge_position": ("edge_sensor", "edge_position"),
    "edge_force": ("edge_load", "y0"),
    "edge_generalized_force": ("edge_force_to_generalized", "generalized_force"),
}
CONTROLLER_LOGGED_OUTPUTS = {
    "test_law": {"joint_reference": ("joint_reference", "y0")},
    "nmpc": {"reference_now": ("previewer", "reference_now"),
             "preview": ("previewer", "preview"),
             "horizon_end_pose": ("previewer", "horizon_end_pose")},
}
OBSERVER_LOGGED_OUTPUTS = {"tau_ext_estimate": ("load_observer", "tau_ext")}
FUSION_FILTERS = ("joint_fusion", "body_fusion")
"""The ComplementaryFilters `_add_fusion` may add, by name."""

SENSOR_LOGGED_OUTPUTS = {"sensed_joint": ("joint_sensor", "measured"),
                         "sensed_pressures": ("pressures_sensor", "measured")}
SOLVE_LOG = "log_solve_record"
"""The logger of the NMPC's solve records (control.records.SolveLog reads it)."""


def logged_outputs(scenario: Scenario) -> dict[str, tuple[str, str]]:
    """Every signal the diagram of this scenario logs."""
    logged = LOGGED_OUTPUTS | CONTROLLER_LOGGED_OUTPUTS[scenario.controller]
    if scenario.soil.enabled:
        logged |= {"edge_force": ("edge_load", "edge_force"),
                   "cut_depth": ("edge_load", "cut_depth")}
    if scenario.controller == "nmpc" and scenario.estimator.enabled:
        logged |= OBSERVER_LOGGED_OUTPUTS
    if scenario.sensors.enabled:
        logged |= SENSOR_LOGGED_OUTPUTS
    if scenario.controller == "nmpc" and scenario.sensors.enabled:
        # The state the NMPC reads before any delay compensation (the compensator's output is
        # not logged: each evaluation is a model rollout).
        logged |= {"measured_state": ("measured_state", "y0")}
    if scenario.plant.supply.flow_limited:
        logged |= {"supply_pressure": ("hydraulics", "supply_pressure")}
    return logged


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


def joint_reference_trajectory(law: TestLaw) -> PiecewisePolynomial:
    if len(law.times_s) == 1:
        return PiecewisePolynomial(np.array([[law.theta1_rad[0]]]))
    return PiecewisePolynomial.CubicShapePreserving(law.times_s, np.array([law.theta1_rad]),
                                                    zero_end_point_derivatives=True)


def build_diagram(scenario: Scenario, meshcat: Meshcat | None = None) -> Diagram:
    """Builds the dozer diagram: body-motion source, plant with prescribed body motion, valve,
    cylinder hydraulics, edge load, the controller (the NMPC with its previewer, or the PD test
    law) and loggers of every signal in `logged_outputs(scenario)`. With a Meshcat, a
    MeshcatVisualizer shows it live. The scenario's physics is checked first
    (`build.scenario_physics.check_physics`), as for a loaded one."""
    check_physics(scenario)
    params = scenario.plant
    builder = DiagramBuilder()
    plant, scene_graph = add_dozer_plant(builder, arm=params.arm)
    check_plant_matches(plant, params.arm)
    nq, nv, nx = plant.num_positions(), plant.num_velocities(), plant.num_multibody_states()
    body_q, arm_q = position_indices(plant)
    _, arm_v = velocity_indices(plant)

    add = builder.AddNamedSystem
    body_motion = add("body_motion", body_motion_source(scenario))
    body_driver = add("body_driver", PrescribedBodyMotion(plant))
    valve = add("valve", SpoolValve(params.valve))
    hydraulics = add("hydraulics", CylinderHydraulics(params))
    edge_sensor = add("edge_sensor", BladeEdgeSensor(plant))
    edge_force = add("edge_force_to_generalized", EdgeForceToGeneralized(plant))
    joint_state = add("joint_state", MatrixGain(_selector([arm_q, nq + arm_v], nx)))
    body_pose = add("body_pose", MatrixGain(_selector(body_q, nx)))
    torque_to_generalized = add("hydraulic_torque_map", MatrixGain(_selector([arm_v], nv).T))
    applied = add("applied_forces", Adder(2, nv))
    total = add("total_forces", Adder(2, nv))

    state = plant.get_state_output_port()
    for consumer in (joint_state, body_pose):
        builder.Connect(state, consumer.get_input_port())
    for consumer in (body_driver, edge_sensor, edge_force):
        builder.Connect(state, consumer.GetInputPort("plant_state"))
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
        builder.Connect(edge_load.GetOutputPort("edge_force"),
                        edge_force.GetInputPort("edge_force"))
    else:
        edge_load = add("edge_load", TrajectorySource(edge_load_trajectory(scenario.edge_load,
                                                                           scenario.duration_s)))
        builder.Connect(edge_load.get_output_port(), edge_force.GetInputPort("edge_force"))
    builder.Connect(torque_to_generalized.get_output_port(), applied.get_input_port(0))
    builder.Connect(edge_force.GetOutputPort("generalized_force"), applied.get_input_port(1))
    for source, sink in (("pose", "desired_pose"), ("velocity", "desired_velocity"),
                         ("acceleration", "desired_acceleration")):
        builder.Connect(body_motion.GetOutputPort(source), body_driver.GetInputPort(sink))
    builder.Connect(applied.get_output_port(), body_driver.GetInputPort("applied_force"))
    builder.Connect(applied.get_output_port(), total.get_input_port(0))
    builder.Connect(body_driver.GetOutputPort("generalized_force"), total.get_input_port(1))
    builder.Connect(total.get_output_port(), plant.get_applied_generalized_force_input_port())

    measured = _add_sensors(builder, scenario, {
        "joint": joint_state.get_output_port(),
        "pressures": hydraulics.GetOutputPort("pressures"),
        "body_pose": body_motion.GetOutputPort("pose"),
        "body_velocity": body_motion.GetOutputPort("velocity"),
        "spool": valve.GetOutputPort("spool")})
    if scenario.controller == "nmpc":
        controller = _add_nmpc(builder, scenario, body_motion, measured, valve)
    else:
        law = scenario.test_law
        reference = add("joint_reference", TrajectorySource(joint_reference_trajectory(law),
                                                            output_derivative_order=1))
        controller = add("controller", JointPdValveLaw(law.kp_per_rad, law.kd_s_per_rad))
        builder.Connect(measured["joint"], controller.GetInputPort("joint_state"))
        builder.Connect(reference.get_output_port(), controller.GetInputPort("joint_reference"))
        builder.Connect(controller.GetOutputPort("command"), valve.GetInputPort("command"))

    systems = {s.get_name(): s for s in builder.GetSystems()}
    for log_name, (system_name, port_name) in logged_outputs(scenario).items():
        logger = LogVectorOutput(systems[system_name].GetOutputPort(port_name), builder,
                                 scenario.log_period_s)
        logger.set_name(f"log_{log_name}")
    if scenario.controller == "nmpc":
        # One sample per solve: the record logged at t_k is that of the solve at t_{k-1} (a
        # publish sees the state held before that instant's update).
        LogVectorOutput(controller.GetOutputPort("solve_record"), builder,
                        scenario.nmpc.timing.sample_time_s).set_name(SOLVE_LOG)

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat).set_name("meshcat_visualizer")

    diagram = builder.Build()
    diagram.set_name(f"dozer_{scenario.name}")
    return diagram


def _add_sensors(builder: DiagramBuilder, scenario: Scenario, true_ports: dict) -> dict:
    """What the controller reads, by name (joint, pressures, body_pose, body_velocity, spool):
    with scenario.sensors.enabled the outputs of SampledSensors ("<name>_sensor") on the
    plant's signals, else the plant's signals themselves. Without measure_spool there is no
    "spool": the controller predicts it (see _add_nmpc)."""
    sensors = scenario.sensors
    if not sensors.enabled:
        return dict(true_ports)
    measured = {}
    for name, sensor in make_sensors(sensors, scenario.measurement_delay_steps(),
                                     scenario.plant.valve.natural_frequency_rad_s).items():
        builder.AddNamedSystem(f"{name}_sensor", sensor)
        builder.Connect(true_ports[name], sensor.get_input_port())
        measured[name] = sensor.get_output_port()
    return _add_fusion(builder, sensors, measured)


def _add_fusion(builder: DiagramBuilder, sensors, measured: dict) -> dict:
    """The joint angle and the body pitch fused with their gyros (SensorParams.fusion):
    "joint_fusion" on [theta1, theta1_dot]; "body_fusion" on the body's [x, z, pitch, x_dot,
    z_dot, pitch_dot], its pitch only. A time constant of 0 leaves that signal as measured."""
    fusion, h = sensors.fusion, sensors.sample_period_s
    measured = dict(measured)
    if fusion.joint_time_constant_s > 0:
        joint = builder.AddNamedSystem("joint_fusion", ComplementaryFilter(
            1, h, fusion.joint_time_constant_s))
        builder.Connect(measured["joint"], joint.get_input_port())
        measured["joint"] = joint.get_output_port()
    if fusion.pitch_time_constant_s > 0:
        body_state = builder.AddNamedSystem("body_measured_state", Multiplexer([3, 3]))
        builder.Connect(measured["body_pose"], body_state.get_input_port(0))
        builder.Connect(measured["body_velocity"], body_state.get_input_port(1))
        body = builder.AddNamedSystem("body_fusion", ComplementaryFilter(
            3, h, [0.0, 0.0, fusion.pitch_time_constant_s]))
        builder.Connect(body_state.get_output_port(), body.get_input_port())
        split = builder.AddNamedSystem("body_fused_state", Demultiplexer([3, 3]))
        builder.Connect(body.get_output_port(), split.get_input_port())
        measured["body_pose"], measured["body_velocity"] = (split.get_output_port(0),
                                                            split.get_output_port(1))
    return measured


def _add_command_path(builder: DiagramBuilder, scenario: Scenario, controller, valve):
    """Controller -> valve, through the pilot stage's dead time (a zero-order hold sampling
    the held command d after each NMPC sample: exactly a delay d < Ts of a held signal).
    Returns the port of the command as the valve receives it."""
    command = controller.GetOutputPort("command")
    dead_time = scenario.delays.valve_dead_time_s
    if dead_time > 0:
        hold = builder.AddNamedSystem("valve_dead_time", ZeroOrderHold(
            scenario.nmpc.timing.sample_time_s, 1, dead_time))
        builder.Connect(command, hold.get_input_port())
        command = hold.get_output_port()
    builder.Connect(command, valve.GetInputPort("command"))
    return command


def _spool_port(builder: DiagramBuilder, scenario: Scenario, model, measured, applied):
    """The spool state the NMPC reads: measured (the plant's, or its sensor's), or predicted
    from the commands the valve received through the model's spool dynamics (eq. 4) when the
    sensors are on without measure_spool. For the delay compensator the prediction is aged
    like the sensed signals (a noise-free copy of the bus delay) so that its state is one
    instant's."""
    if "spool" in measured:
        return measured["spool"]
    predictor = builder.AddNamedSystem("spool_predictor", SpoolValve(model.valve))
    builder.Connect(applied, predictor.GetInputPort("command"))
    spool = predictor.GetOutputPort("spool")
    if scenario.delays.compensate:
        echo = builder.AddNamedSystem("spool_echo", SampledSensor(
            2, scenario.sensors.sample_period_s, 0.0,
            delay_steps=scenario.measurement_delay_steps(), stream=STREAMS["spool_echo"]))
        builder.Connect(spool, echo.get_input_port())
        spool = echo.get_output_port()
    return spool


def _add_nmpc(builder: DiagramBuilder, scenario: Scenario, body_motion, measured: dict, valve):
    """The paper's controller (Fig. 4): previewer -> NMPC, fed the measured state (eq. 14)."""
    settings = scenario.nmpc
    ts, horizon = settings.timing.sample_time_s, settings.problem.prediction_horizon
    model = controller_params(scenario)
    delays = scenario.delays
    compensated = ((scenario.measurement_age_s(), delays.valve_dead_time_s)
                   if delays.compensate else (0.0, 0.0))
    desired = desired_elevation(scenario.reference)
    preview = settings.previewer
    if preview.kind == "terrain":
        previewer = builder.AddNamedSystem("previewer", TerrainPreviewer(
            model.arm, desired, ts, horizon, preview.ik_iterations, body_motion.grid,
            model.undercarriage, *compensated))
        builder.Connect(body_motion.GetOutputPort("ground"), previewer.GetInputPort("ground"))
    else:
        previewer = builder.AddNamedSystem("previewer", ReferencePreviewer(
            model.arm, desired, ts, horizon, preview.ik_iterations, *compensated))
    joint_range = physics.joint_range(model.arm, model.cylinder)
    controller = builder.AddNamedSystem("controller",
                                        NmpcController(model, settings, joint_range))
    applied = _add_command_path(builder, scenario, controller, valve)
    state = builder.AddNamedSystem("measured_state", Multiplexer([2, 2, 2]))
    builder.Connect(measured["body_pose"], previewer.GetInputPort("body_pose"))
    builder.Connect(measured["body_velocity"], previewer.GetInputPort("body_velocity"))
    builder.Connect(measured["joint"], previewer.GetInputPort("joint_state"))
    builder.Connect(measured["joint"], state.get_input_port(0))
    builder.Connect(measured["pressures"], state.get_input_port(1))
    builder.Connect(_spool_port(builder, scenario, model, measured, applied),
                    state.get_input_port(2))
    consumers = [controller]
    if scenario.delays.compensate:
        compensator = builder.AddNamedSystem("delay_compensator", DelayCompensator(
            controller.model, ts, scenario.measurement_age_s(),
            scenario.delays.valve_dead_time_s))
        builder.Connect(state.get_output_port(), compensator.GetInputPort("measured_state"))
        builder.Connect(controller.GetOutputPort("command"), compensator.GetInputPort("command"))
        builder.Connect(compensator.GetOutputPort("state"), controller.GetInputPort("state"))
        consumers.append(compensator)
    else:
        builder.Connect(state.get_output_port(), controller.GetInputPort("state"))
    builder.Connect(previewer.GetOutputPort("preview"), controller.GetInputPort("reference"))
    if settings.model.use_body_pitch:
        pitch = builder.AddNamedSystem("body_pitch", MatrixGain(_selector([2], 3)))
        builder.Connect(measured["body_pose"], pitch.get_input_port())
        for consumer in consumers:
            builder.Connect(pitch.get_output_port(), consumer.GetInputPort("body_pitch"))
    if scenario.estimator.enabled:
        observer = builder.AddNamedSystem("load_observer", LoadObserver(
            model, scenario.estimator.bandwidth_rad_s,
            model_uses_body_pitch=settings.model.use_body_pitch))
        builder.Connect(measured["joint"], observer.GetInputPort("joint_state"))
        builder.Connect(measured["pressures"], observer.GetInputPort("pressures"))
        builder.Connect(measured["body_pose"], observer.GetInputPort("body_pose"))
        builder.Connect(measured["body_velocity"], observer.GetInputPort("body_velocity"))
        # No accelerometer model: the body's accelerations reach the observer exact.
        builder.Connect(body_motion.GetOutputPort("acceleration"),
                        observer.GetInputPort("body_acceleration"))
        for consumer in consumers:
            builder.Connect(observer.GetOutputPort("tau_unmodelled"),
                            consumer.GetInputPort("tau_ext"))
    return controller


def set_initial_state(diagram: Diagram, context: Context, scenario: Scenario) -> None:
    """The scenario's initial conditions (`build.scenario_physics.initial_conditions`) in the
    context: the body on its pose and rates at t = 0, joint 1 at rest at its initial angle, the
    valve centred, and chamber pressures that hold the blade still there."""
    initial = initial_conditions(scenario)
    plant = diagram.GetSubsystemByName("plant")
    body_q, arm_q = position_indices(plant)
    body_v, arm_v = velocity_indices(plant)
    source = diagram.GetSubsystemByName("body_motion")
    if isinstance(source, TerrainBodyMotion):
        source.initialize(source.GetMyMutableContextFromRoot(context), initial.body_pose,
                          initial.body_velocity, initial.edge_position)
    q = np.zeros(plant.num_positions())
    v = np.zeros(plant.num_velocities())
    q[body_q] = initial.body_pose
    v[body_v] = initial.body_velocity
    q[arm_q] = initial.theta1_rad
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(context),
                                    np.concatenate([q, v]))
    params = scenario.plant
    # The pressures hold the blade against gravity and whatever load acts on the edge at t = 0.
    edge_load = diagram.GetSubsystemByName("edge_force_to_generalized")
    load_torque = edge_load.GetOutputPort("generalized_force").Eval(
        edge_load.GetMyContextFromRoot(context))[arm_v]
    p_a, p_b = physics.holding_pressures(params.arm, params.cylinder, initial.theta1_rad,
                                         scenario.initial_pressure_a_pa,
                                         body_pitch=initial.body_pose[2],
                                         applied_torque=load_torque)
    hydraulics = diagram.GetSubsystemByName("hydraulics")
    hydraulics.set_pressures(hydraulics.GetMyMutableContextFromRoot(context), p_a, p_b)
    # The sensors read the initial state (before their first samples), then the gyro fusion
    # and the observer start from what they read, in that order.
    sensors = [name if name == "spool_echo" else f"{name}_sensor" for name in STREAMS]
    for system_name in [*sensors, *FUSION_FILTERS, "load_observer"]:
        if diagram.HasSubsystemNamed(system_name):
            system = diagram.GetSubsystemByName(system_name)
            system.initialize(system.GetMyMutableContextFromRoot(context))
