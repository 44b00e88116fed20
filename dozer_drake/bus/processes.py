"""The two process diagrams: the machine (`build.machine.build_machine`) and the controller
(`build.controller.build_controller`), each with LCM on its side of the port boundary that
`build.diagram.build_diagram` wires in-process.

Machine process: the command subscriber -> `CommandDecoder` -> the machine's command inputs;
each machine output a controller may read -> `SignalEncoder` -> a publisher, every
`sample_period_s(scenario)`. Controller process: a subscriber -> `SignalDecoder` per controller
input; the controller's command ports -> `CommandEncoder` -> a publisher every sample time Ts,
`COMMAND_PUBLISH_OFFSET_S` after the NMPC's update. Both hold an `LcmInterfaceSystem`; the
loggers are those of `build_diagram`, each on the side that has its signal.
"""

from __future__ import annotations

from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem

from dozer_drake.build.controller import build_controller
from dozer_drake.build.diagram import (
    CONTROLLER,
    MACHINE,
    SOLVE_LOG,
    add_loggers,
    add_solve_logger,
    logged_outputs,
)
from dozer_drake.build.faults import add_command_faults, connect_signal
from dozer_drake.build.machine import COMMAND_INPUTS, build_machine
from dozer_drake.build.scenario_physics import command_plan_length
from dozer_drake.bus.channels import COMMAND_CHANNEL, SENSED_SIGNALS, channel
from dozer_drake.bus.codec import CommandDecoder, CommandEncoder, SignalDecoder, SignalEncoder
from dozer_drake.bus.dozer_lcm import signal_t, valve_command_t
from dozer_drake.scenario import Scenario

COMMAND_PUBLISH_OFFSET_S = 1e-4
"""The command is published this long after each of the controller's samples: a publish at the
sample instant itself would see the command held before that sample's update."""

COMMAND_LOGS = ("command", "reference_now", "joint_reference")
"""Controller signals the machine process logs from the commands it receives (the command and
the reference it carries), under the in-process loggers' names."""


def sample_period_s(scenario: Scenario) -> float:
    """Every sensor channel's publish period: the sensors' sample period (with sensors off, the
    exact signals are sampled at that period too)."""
    return scenario.sensors.sample_period_s


def build_machine_process(scenario: Scenario, lcm: DrakeLcmInterface, meshcat=None) -> Diagram:
    """The machine process's diagram ("machine_process"): the machine ("machine") fed by the
    command channel, publishing its sensed outputs, with the machine-side loggers and
    "log_command_stamp" (the stamps of the commands it received)."""
    builder = DiagramBuilder()
    add = builder.AddNamedSystem
    add("lcm", LcmInterfaceSystem(lcm))
    machine = add(MACHINE, build_machine(scenario, meshcat))
    subscriber = add("command_subscriber",
                     LcmSubscriberSystem.Make(COMMAND_CHANNEL, valve_command_t, lcm))
    decoder = add("command_decoder", CommandDecoder(command_plan_length(scenario)))
    builder.Connect(subscriber.get_output_port(), decoder.get_input_port())
    # The command's faults act where it enters the machine, as in-process.
    received = add_command_faults(builder, scenario, *(decoder.GetOutputPort(name)
                                                       for name in COMMAND_INPUTS))
    for name, port in zip(COMMAND_INPUTS, received, strict=True):
        builder.Connect(port, machine.GetInputPort(name))
    period = sample_period_s(scenario)
    for name in SENSED_SIGNALS:
        if not machine.HasOutputPort(name):
            continue
        port = machine.GetOutputPort(name)
        encoder = add(f"{name}_encoder", SignalEncoder(port.size(), period))
        publisher = add(f"{name}_publisher", LcmPublisherSystem.Make(
            channel(name), signal_t, lcm, publish_period=period))
        builder.Connect(port, encoder.get_input_port())
        builder.Connect(encoder.get_output_port(), publisher.get_input_port())
    received = {"command": decoder.GetOutputPort("valve_command"),
                "reference_now": decoder.GetOutputPort("command_reference"),
                "joint_reference": decoder.GetOutputPort("command_reference")}
    ports = {}
    for name, (half, port_name) in logged_outputs(scenario).items():
        if half == MACHINE:
            ports[name] = machine.GetOutputPort(port_name)
        elif name in COMMAND_LOGS:
            ports[name] = received[name]
    ports["command_stamp"] = decoder.GetOutputPort("command_stamp")
    add_loggers(builder, scenario, ports)
    diagram = builder.Build()
    diagram.set_name("machine_process")
    return diagram


def controller_channels(controller: Diagram) -> dict[str, str]:
    """The channel of each of the controller's input ports, by port name (a "<name>_stamp"
    port reads the stamp of its signal's channel)."""
    names = [controller.get_input_port(i).get_name()
             for i in range(controller.num_input_ports())]
    return {name: channel(name) for name in names if not name.endswith("_stamp")}


def build_controller_process(scenario: Scenario, lcm: DrakeLcmInterface) -> Diagram:
    """The controller process's diagram ("controller_process"): the controller ("controller")
    fed by the sensor channels it reads, publishing its commands, with the controller-side
    loggers (those `build_diagram` logs from the controller, but the command and the reference
    it carries, which the machine process logs) and the NMPC's solve log."""
    builder = DiagramBuilder()
    add = builder.AddNamedSystem
    add("lcm", LcmInterfaceSystem(lcm))
    controller = add(CONTROLLER, build_controller(scenario))
    for name, channel_name in controller_channels(controller).items():
        subscriber = add(f"{name}_subscriber",
                         LcmSubscriberSystem.Make(channel_name, signal_t, lcm))
        decoder = add(f"{name}_decoder", SignalDecoder(controller.GetInputPort(name).size()))
        builder.Connect(subscriber.get_output_port(), decoder.get_input_port())
        # The sensors' faults act where they enter the controller, as in-process.
        connect_signal(builder, scenario, name, decoder.GetOutputPort("value"),
                       decoder.GetOutputPort("stamp"), controller)
    encoder = add("command_encoder", CommandEncoder(command_plan_length(scenario)))
    for name in COMMAND_INPUTS:
        builder.Connect(controller.GetOutputPort(name), encoder.GetInputPort(name))
    publisher = add("command_publisher", LcmPublisherSystem.Make(
        COMMAND_CHANNEL, valve_command_t, lcm,
        publish_period=scenario.nmpc.timing.sample_time_s,
        publish_offset=COMMAND_PUBLISH_OFFSET_S))
    builder.Connect(encoder.get_output_port(), publisher.get_input_port())
    add_loggers(builder, scenario, {
        name: controller.GetOutputPort(port_name)
        for name, (half, port_name) in logged_outputs(scenario).items()
        if half == CONTROLLER and name not in COMMAND_LOGS})
    if scenario.controller == "nmpc":
        add_solve_logger(builder, scenario, controller)
    diagram = builder.Build()
    diagram.set_name("controller_process")
    return diagram


def publishers(diagram: Diagram) -> list[LcmPublisherSystem]:
    """The diagram's LCM publishers (to publish the initial state again, ForcedPublish)."""
    return [system for system in diagram.GetSystems()
            if isinstance(system, LcmPublisherSystem)]


def clear_logs(diagram: Diagram, context: Context) -> None:
    """Empties every logger's log (before a second Simulator.Initialize, which logs t0 again)."""
    for system in diagram.GetSystems():
        if system.get_name().startswith("log_"):
            system.FindMutableLog(context).Clear()


def collect_logs(diagram: Diagram, context: Context) -> dict:
    """Every logger's samples by name ("log_<name>" -> name): samples x channels, "time" the
    times of the first."""
    logs = {}
    for system in diagram.GetSystems():
        name = system.get_name()
        if name.startswith("log_") and name != SOLVE_LOG:
            log = system.FindLog(context)
            logs[name[4:]] = log.data().T.copy()
            logs.setdefault("time", log.sample_times().copy())
    return logs
