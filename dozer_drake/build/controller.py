"""The controller: what runs on the machine's computer (the gyro fusion, the spool predictor,
the delay compensator, the previewer, the NMPC and the load observer; or the PD test law), as
one Diagram with a port boundary (`build_controller`).

Its inputs carry the names of the machine's sensor outputs (`build.machine.build_machine`), and
it reads nothing else of the machine: what it knows of the machine beyond them (the spool
dynamics, the pilot stage's dead time, the delays) is its own model's copy.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, InputPort, OutputPort
from pydrake.systems.primitives import (
    Demultiplexer,
    MatrixGain,
    Multiplexer,
    TrajectorySource,
    ZeroOrderHold,
)
from pydrake.trajectories import PiecewisePolynomial

from dozer_drake.build.estimation import ESTIMATOR, add_state_estimator
from dozer_drake.build.faults import MONITORED, input_range, solver_failure_windows
from dozer_drake.build.lookup import find_system
from dozer_drake.build.scenario_physics import (
    check_physics,
    command_plan_length,
    controller_params,
    desired_elevation,
    original_ground,
)
from dozer_drake.model import physics
from dozer_drake.parameters import SensorParams
from dozer_drake.scenario import Scenario, TestLaw
from dozer_drake.systems.body_rate_filter import BodyRateFilter
from dozer_drake.systems.command_stamp import MESSAGE_PORTS, CommandStamp
from dozer_drake.systems.delay_compensator import DelayCompensator
from dozer_drake.systems.flow_gain_observer import FlowGainObserver
from dozer_drake.systems.input_monitor import FaultSupervisor, InputMonitor
from dozer_drake.systems.load_observer import LoadObserver
from dozer_drake.systems.measurement_filter import ComplementaryFilter
from dozer_drake.systems.nmpc import NmpcController
from dozer_drake.systems.previewer import ReferencePreviewer
from dozer_drake.systems.sensors import STREAMS, SampledSensor
from dozer_drake.systems.state_coaster import ModelCoaster, RateCoaster
from dozer_drake.systems.terrain import TerrainPreviewer
from dozer_drake.systems.test_law import JointPdValveLaw
from dozer_drake.systems.valve import SpoolValve

INITIALIZED = ("spool_echo", "joint_fusion", "body_fusion", ESTIMATOR, "body_rate_filter",
               "load_observer")
"""The controller's systems that start from what they read (`set_controller_initial_state`),
in the order they are initialised: each reads the one before."""


INPUTS = ("joint", "pressures", "body_pose", "body_velocity", "spool", "body_acceleration",
          "ground", "laser", "gnss_blade", "gnss_cab", "vertical_acceleration")
"""The controller's input ports, in their order (each only when the controller reads it)."""


class _Inputs:
    """The controller's signals by name: each a controller input port (`INPUTS`) until an inner
    system replaces it (the fused joint). `export` exports the inputs once every reader is
    known, each to all its readers: a `MONITORED` one through its InputMonitor
    ("monitor_<name>"), whose stamp input is exported as "<name>_stamp", whose status
    goes to the FaultSupervisor and whose "coasted" input reads what `coast` named for it."""

    def __init__(self, builder: DiagramBuilder, scenario: Scenario, supervisor: FaultSupervisor):
        self._builder = builder
        self._scenario, self._supervisor = scenario, supervisor
        self._inner: dict[str, OutputPort] = {}
        self._readers: dict[str, list[InputPort]] = {}
        self._coasted: dict[str, OutputPort] = {}

    def connect(self, name: str, *sinks: InputPort) -> None:
        for sink in sinks:
            if name in self._inner:
                self._builder.Connect(self._inner[name], sink)
            else:
                self._readers.setdefault(name, []).append(sink)

    def connect_read(self, name: str, sink: InputPort) -> None:
        """The input as read (its monitor's output), even where an inner system replaced it."""
        self._readers.setdefault(name, []).append(sink)

    def replace(self, name: str, port: OutputPort) -> None:
        self._inner[name] = port

    def coast(self, name: str, port: OutputPort) -> None:
        """What the input `name` coasts on while its monitor finds it invalid."""
        self._coasted[name] = port

    def export(self) -> None:
        for name in INPUTS:
            readers = self._readers.pop(name, [])
            if readers and name in MONITORED:
                monitor = self._monitor(name, readers[0].size())
                for sink in readers:
                    self._builder.Connect(monitor.GetOutputPort("value"), sink)
                readers = [monitor.GetInputPort("value")]
                self._builder.ExportInput(monitor.GetInputPort("stamp"), f"{name}_stamp")
            first, *others = readers or [None]
            if first is not None:
                self._builder.ExportInput(first, name)
            for sink in others:
                self._builder.ConnectInput(name, sink)
        assert not self._readers, f"inputs not in INPUTS: {sorted(self._readers)}"

    def _monitor(self, name: str, size: int) -> InputMonitor:
        scenario = self._scenario
        sensors = scenario.sensors
        monitor = self._builder.AddNamedSystem(f"monitor_{name}", InputMonitor(
            size, sensors.sample_period_s, scenario.nmpc.timing.sample_time_s,
            *input_range(scenario, name, size), scenario.fault_handling,
            check_freeze=_reading_is_noisy(sensors, name),
            rate_pair=(0, 1) if name == "joint" else None))
        self._builder.Connect(monitor.GetOutputPort("status"),
                              self._supervisor.GetInputPort(f"{name}_status"))
        if name in self._coasted:
            self._builder.Connect(self._coasted[name], monitor.GetInputPort("coasted"))
        return monitor


def _reading_is_noisy(sensors, name: str) -> bool:
    """Whether a bit-identical repeat of `name`'s reading means a frozen sensor: only a noisy
    reading changes at every sample (a noise-free one repeats legitimately while at rest)."""
    if not sensors.enabled:
        return False
    if name == "joint":
        return sensors.joint.angle_noise_rad > 0.0 or sensors.joint.rate_noise_rad_s > 0.0
    if name == "pressures":
        return sensors.pressure.noise_pa > 0.0
    return False


def joint_reference_trajectory(law: TestLaw) -> PiecewisePolynomial:
    """The test law's [theta1_ref, theta1_ref_dot]: its knots, shape-preserving cubic."""
    if len(law.times_s) == 1:
        return PiecewisePolynomial(np.array([[law.theta1_rad[0]]]))
    return PiecewisePolynomial.CubicShapePreserving(law.times_s, np.array([law.theta1_rad]),
                                                    zero_end_point_derivatives=True)


def build_controller(scenario: Scenario) -> Diagram:
    """The controller as a Diagram named "controller": the NMPC of scenario.controller "nmpc"
    (Fig. 4: previewer -> NMPC, fed the measured state of eq. 14) with what the scenario adds
    to it, or the PD test law. With scenario.sensors.enabled, the joint angle and the body
    pitch are read through their gyro fusion (`ComplementaryFilter`, sensors.fusion). The
    scenario's physics is checked first (`build.scenario_physics.check_physics`).

    Input ports (named as the machine's outputs they read; see `build.machine.build_machine`):
      joint: [theta1 (rad), theta1_dot (rad/s)].
      pressures: [p_a, p_b] (Pa); NMPC only.
      body_pose: [x (m), z (m), pitch (rad)]; NMPC only.
      body_velocity: [x_dot (m/s), z_dot (m/s), pitch_dot (rad/s)]; NMPC only.
      spool: [x_v, x_v_dot (1/s)]; NMPC with `SensorParams.reads_spool` (else the spool is
        predicted from the commands: "spool_predictor").
      body_acceleration: [x_ddot, z_ddot, pitch_ddot] (m/s^2, rad/s^2); NMPC with
        estimator.enabled (the load observer's).
      ground: the cut ground's heights on the terrain's grid (m); nmpc.previewer.kind
        "terrain".
      laser, gnss_blade, gnss_cab: the world sensors' messages; with sensing.estimator "ekf"
        and the suite naming them.
      vertical_acceleration: the chassis IMU's [z_ddot] (m/s^2), when the EKF reads it
        (`Sensing.reads_acceleration`).
    Output ports:
      valve_command: the valve command u in [-1, 1] (held between the NMPC's samples).
      The command message (`systems.command_stamp.MESSAGE_PORTS`, the machine's inputs):
      command_plan: the plan from the latest sample on (`build.scenario_physics.
        command_plan_length`: the NMPC's Nc, all centre in the safe state; the test law's
        command alone), its first the valve_command.
      command_stamp: [sequence, time (s)] of the latest sample (`CommandStamp`).
      command_reference: [theta1_ref (rad), desired edge elevation (m) (NMPC) or
        theta1_ref_dot (rad/s) (test law)] at the latest sample, for the valve driver's band.
      command_checksum: the message's CRC-32 (`systems.command_stamp.command_checksum`).
      NMPC: solve_record (the latest `SolveRecord` as a vector); reference_now, preview,
        horizon_end_pose (the previewer's, see ReferencePreviewer); measured_state: the
        state [theta1, theta1_dot, p_a, p_b, x_v, x_v_dot] before any delay compensation;
        with estimator.enabled, tau_ext_estimate: the observer's external joint torque (N m);
        with estimator.flow_gain.enabled, flow_gain_estimate: the valve's flow over the
        model's (`FlowGainObserver`).
      Test law: joint_reference: [theta1_ref (rad), theta1_ref_dot (rad/s)].
      With sensing.estimator "ekf": estimator_state (`model.ekf.STATE`) and
        estimator_covariance (row-major), the EKF's ("state_estimator",
        `build.estimation.add_state_estimator`) in place of the complementary filters.
    """
    check_physics(scenario)
    builder = DiagramBuilder()
    nmpc = scenario.controller == "nmpc"
    supervisor = builder.AddNamedSystem("fault_supervisor", FaultSupervisor(
        list(MONITORED), scenario.fault_handling, scenario.nmpc.timing.sample_time_s, nmpc))
    inputs = _Inputs(builder, scenario, supervisor)
    if scenario.sensors.enabled and scenario.sensing.estimator == "ekf":
        add_state_estimator(builder, scenario, inputs)  # the scenario's checks: NMPC only
    elif scenario.sensors.enabled:
        _add_fusion(builder, scenario.sensors, inputs, body=nmpc)
    if nmpc:
        _add_nmpc(builder, scenario, inputs, supervisor)
    else:
        law = scenario.test_law
        reference = builder.AddNamedSystem("joint_reference", TrajectorySource(
            joint_reference_trajectory(law), output_derivative_order=1))
        pd = builder.AddNamedSystem("test_law", JointPdValveLaw(law.kp_per_rad,
                                                                law.kd_s_per_rad))
        inputs.connect("joint", pd.GetInputPort("joint_state"))
        builder.Connect(reference.get_output_port(), pd.GetInputPort("joint_reference"))
        builder.Connect(pd.GetOutputPort("command"), supervisor.GetInputPort("command"))
        builder.ExportOutput(supervisor.GetOutputPort("command"), "valve_command")
        builder.ExportOutput(reference.get_output_port(), "joint_reference")
        _add_command_stamp(builder, scenario, pd.GetOutputPort("command"),
                           supervisor.GetOutputPort("fault"), reference.get_output_port())
    builder.ExportOutput(supervisor.GetOutputPort("fault"), "fault")
    inputs.export()
    controller = builder.Build()
    controller.set_name("controller")
    return controller


def _add_fusion(builder: DiagramBuilder, sensors: SensorParams, inputs: _Inputs,
                body: bool) -> None:
    """The joint angle and the body pitch fused with their gyros (SensorParams.fusion):
    "joint_fusion" on [theta1, theta1_dot]; with `body` (a controller that reads the body),
    "body_fusion" on the body's [x, z, pitch, x_dot, z_dot, pitch_dot], its pitch only. A time
    constant of 0 leaves that signal as measured."""
    fusion, h = sensors.fusion, sensors.sample_period_s
    if fusion.joint_time_constant_s > 0:
        joint = builder.AddNamedSystem("joint_fusion", ComplementaryFilter(
            1, h, fusion.joint_time_constant_s))
        inputs.connect("joint", joint.get_input_port())
        inputs.replace("joint", joint.get_output_port())
    if body and fusion.pitch_time_constant_s > 0:
        body_state = builder.AddNamedSystem("body_measured_state", Multiplexer([3, 3]))
        inputs.connect("body_pose", body_state.get_input_port(0))
        inputs.connect("body_velocity", body_state.get_input_port(1))
        body = builder.AddNamedSystem("body_fusion", ComplementaryFilter(
            3, h, [0.0, 0.0, fusion.pitch_time_constant_s]))
        builder.Connect(body_state.get_output_port(), body.get_input_port())
        split = builder.AddNamedSystem("body_fused_state", Demultiplexer([3, 3]))
        builder.Connect(body.get_output_port(), split.get_input_port())
        inputs.replace("body_pose", split.get_output_port(0))
        inputs.replace("body_velocity", split.get_output_port(1))


def _spool(builder: DiagramBuilder, scenario: Scenario, model, command: OutputPort,
           inputs: _Inputs, sink: InputPort) -> None:
    """The spool state the NMPC reads into `sink`: the machine's (`SensorParams.reads_spool`), or
    predicted through the model's spool dynamics (eq. 4) from the commands as the valve
    receives them: the controller's own copy of the pilot stage's dead time (the machine's
    "valve_dead_time": a hold of the same period and offset, so the two hold the same value).
    For the delay compensator the prediction is aged like the sensed signals (a noise-free
    copy of the bus delay) so that its state is one instant's."""
    if scenario.sensors.reads_spool:
        inputs.connect("spool", sink)
        return
    dead_time = scenario.delays.valve_dead_time_s
    if dead_time > 0:
        hold = builder.AddNamedSystem("valve_dead_time_model", ZeroOrderHold(
            scenario.nmpc.timing.sample_time_s, 1, dead_time))
        builder.Connect(command, hold.get_input_port())
        command = hold.get_output_port()
    predictor = builder.AddNamedSystem("spool_predictor", SpoolValve(model.valve))
    builder.Connect(command, predictor.GetInputPort("command"))
    spool = predictor.GetOutputPort("spool")
    if scenario.delays.compensate:
        echo = builder.AddNamedSystem("spool_echo", SampledSensor(
            2, scenario.sensors.sample_period_s, 0.0,
            delay_steps=scenario.measurement_delay_steps(), stream=STREAMS["spool_echo"]))
        builder.Connect(spool, echo.get_input_port())
        spool = echo.get_output_port()
    builder.Connect(spool, sink)


def _add_nmpc(builder: DiagramBuilder, scenario: Scenario, inputs: _Inputs,
              supervisor: FaultSupervisor) -> None:
    """The paper's controller (Fig. 4): previewer -> NMPC, fed the measured state (eq. 14).
    Its command goes out through the fault supervisor (centre in the safe state), and what the
    controller predicts from its own command (the spool, the delay compensation) reads the
    command sent."""
    settings = scenario.nmpc
    ts, horizon = settings.timing.sample_time_s, settings.problem.prediction_horizon
    model = controller_params(scenario)
    delays = scenario.delays
    compensated = ((scenario.measurement_age_s(), delays.valve_dead_time_s)
                   if delays.compensate else (0.0, 0.0))
    desired = desired_elevation(scenario.reference)
    preview = settings.previewer
    if preview.kind == "terrain":
        grid, _ = original_ground(scenario)
        previewer = builder.AddNamedSystem("previewer", TerrainPreviewer(
            model.arm, desired, ts, horizon, preview.ik_iterations, grid,
            model.undercarriage, *compensated))
        inputs.connect("ground", previewer.GetInputPort("ground"))
    else:
        previewer = builder.AddNamedSystem("previewer", ReferencePreviewer(
            model.arm, desired, ts, horizon, preview.ik_iterations, *compensated))
    joint_range = physics.joint_range(model.arm, model.cylinder)
    nmpc = builder.AddNamedSystem("nmpc", NmpcController(
        model, settings, joint_range, solver_failure_windows(scenario)))
    builder.Connect(nmpc.GetOutputPort("command"), supervisor.GetInputPort("command"))
    builder.Connect(nmpc.GetOutputPort("solve_record"), supervisor.GetInputPort("solve_record"))
    command = supervisor.GetOutputPort("command")
    state = builder.AddNamedSystem("measured_state", Multiplexer([2, 2, 2]))
    inputs.connect("body_pose", previewer.GetInputPort("body_pose"))
    if preview.rate_filter_time_constant_s > 0:
        rates = builder.AddNamedSystem("body_rate_filter", BodyRateFilter(
            scenario.sensors.sample_period_s, preview.rate_filter_time_constant_s))
        inputs.connect("body_velocity", rates.get_input_port())
        builder.Connect(rates.GetOutputPort("body_velocity"),
                        previewer.GetInputPort("body_velocity"))
        if preview.extrapolation == "constant_acceleration":
            builder.Connect(rates.GetOutputPort("body_acceleration"),
                            previewer.GetInputPort("body_acceleration"))
    else:
        inputs.connect("body_velocity", previewer.GetInputPort("body_velocity"))
    inputs.connect("joint", previewer.GetInputPort("joint_state"), state.get_input_port(0))
    inputs.connect("pressures", state.get_input_port(1))
    _spool(builder, scenario, model, command, inputs, state.get_input_port(2))
    consumers = [nmpc, _add_coasting(builder, scenario, inputs, nmpc, state.get_output_port(),
                                     command)]
    if delays.compensate:
        compensator = builder.AddNamedSystem("delay_compensator", DelayCompensator(
            nmpc.model, ts, scenario.measurement_age_s(), delays.valve_dead_time_s))
        builder.Connect(state.get_output_port(), compensator.GetInputPort("measured_state"))
        builder.Connect(command, compensator.GetInputPort("command"))
        builder.Connect(compensator.GetOutputPort("state"), nmpc.GetInputPort("state"))
        consumers.append(compensator)
    else:
        builder.Connect(state.get_output_port(), nmpc.GetInputPort("state"))
    builder.Connect(previewer.GetOutputPort("preview"), nmpc.GetInputPort("reference"))
    if settings.model.use_body_pitch:
        pitch = builder.AddNamedSystem("body_pitch", MatrixGain([[0.0, 0.0, 1.0]]))
        inputs.connect("body_pose", pitch.get_input_port())
        for consumer in consumers:
            builder.Connect(pitch.get_output_port(), consumer.GetInputPort("body_pitch"))
    if scenario.estimator.enabled:
        observer = builder.AddNamedSystem("load_observer", LoadObserver(
            model, scenario.estimator.bandwidth_rad_s,
            model_uses_body_pitch=settings.model.use_body_pitch))
        for name in ("joint_state", "pressures", "body_pose", "body_velocity",
                     "body_acceleration"):
            inputs.connect("joint" if name == "joint_state" else name,
                           observer.GetInputPort(name))
        for consumer in consumers:
            builder.Connect(observer.GetOutputPort("tau_unmodelled"),
                            consumer.GetInputPort("tau_ext"))
        builder.ExportOutput(observer.GetOutputPort("tau_ext"), "tau_ext_estimate")
    flow = scenario.estimator.flow_gain
    if flow.enabled:
        # It reads the state the NMPC reads before any delay compensation: every signal of one
        # age (the predicted spool aged like the sensed ones).
        gain = builder.AddNamedSystem("flow_gain_observer", FlowGainObserver(
            model, scenario.sensors.sample_period_s, flow.time_constant_s,
            flow.prior_flow_m3_s, tuple(flow.gain_range), flow.limit_margin_pa,
            settings.model.limit_valve_smoothing_pa))
        builder.Connect(state.get_output_port(), gain.GetInputPort("measured_state"))
        for consumer in consumers:
            builder.Connect(gain.GetOutputPort("flow_gain"), consumer.GetInputPort("flow_gain"))
        builder.ExportOutput(gain.GetOutputPort("flow_gain"), "flow_gain_estimate")
    builder.ExportOutput(command, "valve_command")
    _add_command_stamp(builder, scenario, nmpc.GetOutputPort("planned_commands"),
                       supervisor.GetOutputPort("fault"), previewer.GetOutputPort("reference_now"))
    builder.ExportOutput(nmpc.GetOutputPort("solve_record"), "solve_record")
    for name in ("reference_now", "preview", "horizon_end_pose"):
        builder.ExportOutput(previewer.GetOutputPort(name), name)
    builder.ExportOutput(state.get_output_port(), "measured_state")


def _add_coasting(builder: DiagramBuilder, scenario: Scenario, inputs: _Inputs,
                  nmpc: NmpcController, state: OutputPort, command: OutputPort) -> ModelCoaster:
    """What a faulted input coasts on (issue 21: a stale or missing sensor coasted by the
    estimator for fault_handling.coast_s): the joint, the pressures and a sensed spool on
    the NMPC's own model from the state it read at the last sample under the command sent
    ("state_coaster", split by "coasted_state"); the body pose on the body's velocity
    ("body_pose_coaster"). Returns the model coaster (it reads tau_ext, body_pitch and
    flow_gain as the NMPC does)."""
    ts = scenario.nmpc.timing.sample_time_s
    coaster = builder.AddNamedSystem("state_coaster", ModelCoaster(nmpc.model, ts))
    builder.Connect(state, coaster.GetInputPort("state"))
    builder.Connect(command, coaster.GetInputPort("command"))
    split = builder.AddNamedSystem("coasted_state", Demultiplexer([2, 2, 2]))
    builder.Connect(coaster.GetOutputPort("state"), split.get_input_port())
    for i, name in enumerate(("joint", "pressures", "spool")):
        inputs.coast(name, split.get_output_port(i))
    pose = builder.AddNamedSystem("body_pose_coaster", RateCoaster(3, ts))
    # As read, not as fused: the fused velocity reads the pose (an algebraic loop).
    inputs.connect_read("body_pose", pose.GetInputPort("value"))
    inputs.connect_read("body_velocity", pose.GetInputPort("rate"))
    inputs.coast("body_pose", pose.GetOutputPort("value"))
    return coaster


def _add_command_stamp(builder: DiagramBuilder, scenario: Scenario, planned: OutputPort,
                       fault: OutputPort, reference: OutputPort) -> None:
    """The command message to the machine's valve driver (`systems.command_stamp.
    MESSAGE_PORTS`, from "command_stamp", `CommandStamp`): the controller's planned commands
    (centre in the fault supervisor's safe state, as its command), their sequence number and
    time, the reference tracked then and the checksum of it all."""
    stamp = builder.AddNamedSystem("command_stamp", CommandStamp(
        scenario.nmpc.timing.sample_time_s, command_plan_length(scenario)))
    builder.Connect(planned, stamp.GetInputPort("planned"))
    builder.Connect(fault, stamp.GetInputPort("fault"))
    builder.Connect(reference, stamp.GetInputPort("reference"))
    for name in MESSAGE_PORTS:
        builder.ExportOutput(stamp.GetOutputPort(name), name)


def set_controller_initial_state(controller: Diagram, context: Context) -> None:
    """Starts the controller's filters from what they read (`INITIALIZED`, in that order), in the
    controller's context (its own root context when built alone, or its subcontext of a larger
    diagram's, once the machine's sensors are initialised)."""
    monitors = [f"monitor_{name}" for name in MONITORED]
    for name in (*monitors, *INITIALIZED):
        if controller.HasSubsystemNamed(name):
            system = find_system(controller, name)
            system.initialize(controller.GetMutableSubsystemContext(system, context))
