"""The one factory of the dozer's system diagram: the machine and the controller (each a
Diagram of its own, `build.machine`, `build.controller`) connected port by port, and the
loggers on their exported ports."""

from __future__ import annotations

from pydrake.geometry import Meshcat
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import LogVectorOutput

from dozer_drake.build.controller import build_controller, set_controller_initial_state
from dozer_drake.build.faults import add_command_faults, connect_signal
from dozer_drake.build.lookup import find_system
from dozer_drake.build.machine import COMMAND_INPUTS, build_machine, set_machine_initial_state
from dozer_drake.scenario import Scenario
from dozer_drake.systems.fault_injection import SampleStamp

__all__ = ["build_diagram", "find_system", "logged_outputs", "set_initial_state"]

MACHINE, CONTROLLER = "machine", "controller"
"""The names of the two subdiagrams in the root diagram."""

# Logged signals: logger name -> (subdiagram, its exported output port). Each logger is
# "log_<name>", at the root, sampled every scenario.log_period_s.
LOGGED_OUTPUTS = {
    "joint_state": (MACHINE, "true_joint_state"),
    "pressures": (MACHINE, "true_pressures"),
    "piston": (MACHINE, "true_piston"),
    "spool": (MACHINE, "true_spool"),
    "command": (CONTROLLER, "valve_command"),
    "body_pose": (MACHINE, "true_body_pose"),
    "edge_position": (MACHINE, "true_edge_position"),
    "edge_force": (MACHINE, "true_edge_force"),
    "edge_generalized_force": (MACHINE, "true_edge_generalized_force"),
    "fault": (CONTROLLER, "fault"),
    "driver_command": (MACHINE, "true_spool_command"),
    "driver_plan_element": (MACHINE, "true_plan_element"),
}
CONTROLLER_LOGGED_OUTPUTS = {
    "test_law": {"joint_reference": (CONTROLLER, "joint_reference")},
    "nmpc": {name: (CONTROLLER, name)
             for name in ("reference_now", "preview", "horizon_end_pose")},
}
SENSOR_LOGGED_OUTPUTS = {"sensed_joint": (MACHINE, "joint"),
                         "sensed_pressures": (MACHINE, "pressures")}
SOLVE_LOG = "log_solve_record"
"""The logger of the NMPC's solve records (control.records.SolveLog reads it)."""


def logged_outputs(scenario: Scenario) -> dict[str, tuple[str, str]]:
    """Every signal the diagram of this scenario logs: name -> (subdiagram, output port)."""
    logged = LOGGED_OUTPUTS | CONTROLLER_LOGGED_OUTPUTS[scenario.controller]
    if scenario.soil.enabled:
        logged |= {"cut_depth": (MACHINE, "true_cut_depth")}
    if scenario.controller == "nmpc" and scenario.estimator.enabled:
        logged |= {"tau_ext_estimate": (CONTROLLER, "tau_ext_estimate")}
    if scenario.controller == "nmpc" and scenario.estimator.flow_gain.enabled:
        logged |= {"flow_gain_estimate": (CONTROLLER, "flow_gain_estimate")}
    if scenario.sensors.enabled:
        logged |= SENSOR_LOGGED_OUTPUTS
    if scenario.controller == "nmpc" and scenario.sensors.enabled:
        # The state the NMPC reads before any delay compensation (the compensator's output is
        # not logged: each evaluation is a model rollout).
        logged |= {"measured_state": (CONTROLLER, "measured_state")}
    if scenario.controller == "nmpc" and scenario.sensing.estimator == "ekf":
        logged |= {"estimate": (CONTROLLER, "estimator_state"),
                   "estimate_covariance": (CONTROLLER, "estimator_covariance")}
    if scenario.plant.supply.flow_limited:
        logged |= {"supply_pressure": (MACHINE, "true_supply_pressure")}
    return logged


def add_loggers(builder: DiagramBuilder, scenario: Scenario, ports: dict[str, OutputPort]):
    """A logger "log_<name>" at the root of each port, sampled every scenario.log_period_s."""
    for name, port in ports.items():
        LogVectorOutput(port, builder, scenario.log_period_s).set_name(f"log_{name}")


def add_solve_logger(builder: DiagramBuilder, scenario: Scenario, controller: Diagram):
    """The logger of the NMPC's solve records (`SOLVE_LOG`): one sample per solve, the
    record logged at t_k being that of the solve at t_{k-1} (a publish sees the state held
    before that instant's update)."""
    LogVectorOutput(controller.GetOutputPort("solve_record"), builder,
                    scenario.nmpc.timing.sample_time_s).set_name(SOLVE_LOG)


def build_diagram(scenario: Scenario, meshcat: Meshcat | None = None) -> Diagram:
    """The dozer diagram: the machine (`build_machine`, named "machine") and the controller
    (`build_controller`, "controller"), each controller input fed by the machine output of its
    name and each machine input (the valve command with its stamp and reference,
    `build.machine.COMMAND_INPUTS`) by the controller output of its name; nothing else crosses.
    At the root, a logger "log_<name>" of every signal in `logged_outputs(scenario)` and, for
    the NMPC, one of its solve records (`SOLVE_LOG`). With a Meshcat, the machine's
    MeshcatVisualizer shows it live. The scenario's physics is checked first
    (`build.scenario_physics.check_physics`), as for a loaded one."""
    builder = DiagramBuilder()
    machine = builder.AddNamedSystem(MACHINE, build_machine(scenario, meshcat))
    controller = builder.AddNamedSystem(CONTROLLER, build_controller(scenario))
    stamp = builder.AddNamedSystem("sample_stamp", SampleStamp(scenario.sensors.sample_period_s))
    for i in range(controller.num_input_ports()):
        name = controller.get_input_port(i).get_name()
        if not name.endswith("_stamp"):
            connect_signal(builder, scenario, name, machine.GetOutputPort(name),
                           stamp.get_output_port(), controller)
    received = add_command_faults(builder, scenario, *(controller.GetOutputPort(name)
                                                       for name in COMMAND_INPUTS))
    for name, port in zip(COMMAND_INPUTS, received, strict=True):
        builder.Connect(port, machine.GetInputPort(name))

    halves = {MACHINE: machine, CONTROLLER: controller}
    add_loggers(builder, scenario, {name: halves[half].GetOutputPort(port_name)
                                    for name, (half, port_name)
                                    in logged_outputs(scenario).items()})
    if scenario.controller == "nmpc":
        add_solve_logger(builder, scenario, controller)
    diagram = builder.Build()
    diagram.set_name(f"dozer_{scenario.name}")
    return diagram


def set_initial_state(diagram: Diagram, context: Context, scenario: Scenario) -> None:
    """The scenario's initial state in the root context: the machine's
    (`build.machine.set_machine_initial_state`: body, joint, valve, holding pressures, the
    sensors' first reading), then the controller's filters from what they read
    (`build.controller.set_controller_initial_state`)."""
    machine, controller = find_system(diagram, MACHINE), find_system(diagram, CONTROLLER)
    set_machine_initial_state(machine, machine.GetMyMutableContextFromRoot(context), scenario)
    set_controller_initial_state(controller, controller.GetMyMutableContextFromRoot(context))
