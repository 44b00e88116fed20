"""Where the faults of `Scenario.faults` act and what the controller checks: the fault
injectors on the signals that cross between the machine and the controller
(`add_fault_injector`, in-process in `build.diagram` and in the two LCM processes of
`bus.processes`), the ranges each controller input is checked against (`input_range`), and
the NMPC's forced solver failures (`solver_failure_windows`)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.primitives import Demultiplexer, Multiplexer

from dozer_drake.build.scenario_physics import controller_params
from dozer_drake.fault_settings import (
    COMMAND,
    SIGNAL_FAULTS,
    SIGNALS,
    ProcessKill,
    SensorDropout,
    SolverFailure,
)
from dozer_drake.model import physics
from dozer_drake.scenario import Scenario
from dozer_drake.systems.fault_injection import FaultInjector

MONITORED = SIGNALS
"""The controller inputs an InputMonitor checks: the machine's signals. The world sensors'
messages (laser, gnss_blade, gnss_cab) carry their own stamps and validity, which the EKF
gates itself."""

STREAMS = {name: 100 + i for i, name in enumerate(SIGNALS + (COMMAND,))}
"""The draw stream of each signal's injector (`systems.fault_injection.draw`)."""



def signal_faults(scenario: Scenario, signal: str) -> list:
    """(entry number, fault) of every fault acting on this signal's messages; a killed process
    is a dropout from its kill on of what it sends (the machine: every sensor; the controller:
    the command)."""
    acting = []
    for entry, fault in enumerate(scenario.faults):
        if isinstance(fault, SIGNAL_FAULTS) and fault.signal == signal:
            acting.append((entry, fault))
        elif isinstance(fault, ProcessKill) and ((fault.process == "controller")
                                                 == (signal == COMMAND)):
            acting.append((entry, SensorDropout(sensor="joint", start_s=fault.at_s)))
    return acting


def solver_failure_windows(scenario: Scenario) -> list[tuple[float, float]]:
    """[start, end) of every forced solver failure (`fault_settings.SolverFailure`)."""
    return [(f.start_s, f.end_s) for f in scenario.faults if isinstance(f, SolverFailure)]


def kill_time_s(scenario: Scenario, process: str) -> float | None:
    """When the scenario kills this process ("controller" or "machine"; the earliest of its
    `ProcessKill` entries), None if never."""
    times = [f.at_s for f in scenario.faults
             if isinstance(f, ProcessKill) and f.process == process]
    return min(times) if times else None


def kill_self() -> None:
    """Ends this process as a kill would (SIGKILL: no outputs, no clean-up), for a
    `ProcessKill` across LCM."""
    import os
    import signal

    os.kill(os.getpid(), signal.SIGKILL)


def signal_period_s(scenario: Scenario, signal: str) -> float:
    """How often the signal's messages come: the sensors' period, or the command's Ts."""
    if signal == COMMAND:
        return scenario.nmpc.timing.sample_time_s
    return scenario.sensors.sample_period_s


def add_fault_injector(builder: DiagramBuilder, scenario: Scenario, signal: str,
                       value: OutputPort, stamp: OutputPort
                       ) -> tuple[OutputPort, OutputPort]:
    """The signal's message (value, stamp) as the receiver gets it: through a FaultInjector
    ("<signal>_faults") when a fault acts on it, unchanged otherwise (a run without faults
    has no injector)."""
    faults = signal_faults(scenario, signal)
    if not faults:
        return value, stamp
    injector = builder.AddNamedSystem(f"{signal}_faults", FaultInjector(
        value.size(), signal_period_s(scenario, signal), faults, scenario.sensors.seed,
        STREAMS[signal]))
    builder.Connect(value, injector.GetInputPort("value"))
    builder.Connect(stamp, injector.GetInputPort("stamp"))
    return injector.GetOutputPort("value"), injector.GetOutputPort("stamp")


def add_command_faults(builder: DiagramBuilder, scenario: Scenario, plan: OutputPort,
                       stamp: OutputPort, reference: OutputPort, checksum: OutputPort
                       ) -> tuple[OutputPort, OutputPort, OutputPort, OutputPort]:
    """The command message (`build.machine.COMMAND_INPUTS`: plan, stamp, reference, checksum)
    as the machine's valve driver receives it: through a FaultInjector ("valve_command_faults",
    on the message's values [plan (n), reference (2), checksum]) when a fault acts on the
    command, unchanged otherwise. The checksum was computed by the controller: a value the
    injector garbles no longer matches it, as a bit error on the wire would not."""
    if not signal_faults(scenario, COMMAND):
        return plan, stamp, reference, checksum
    sizes = [plan.size(), 2, 1]
    message = builder.AddNamedSystem("valve_command_message", Multiplexer(sizes))
    for i, port in enumerate((plan, reference, checksum)):
        builder.Connect(port, message.get_input_port(i))
    value, stamp = add_fault_injector(builder, scenario, COMMAND, message.get_output_port(),
                                      stamp)
    split = builder.AddNamedSystem("valve_command_received", Demultiplexer(sizes))
    builder.Connect(value, split.get_input_port())
    return split.get_output_port(0), stamp, split.get_output_port(1), split.get_output_port(2)


def connect_signal(builder: DiagramBuilder, scenario: Scenario, signal: str,
                   value: OutputPort, stamp: OutputPort, controller) -> None:
    """A machine signal (its value and stamp) into the controller's input of that name,
    through its fault injector (`add_fault_injector`); its stamp into "<signal>_stamp" where
    the controller checks the signal (`MONITORED`)."""
    if not controller.HasInputPort(f"{signal}_stamp"):
        builder.Connect(value, controller.GetInputPort(signal))
        return
    value, stamp = add_fault_injector(builder, scenario, signal, value, stamp)
    builder.Connect(value, controller.GetInputPort(signal))
    builder.Connect(stamp, controller.GetInputPort(f"{signal}_stamp"))


def input_range(scenario: Scenario, signal: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The [low, high] a controller input's values are checked against: what the machine can
    physically read (the joint within its stroke's range and 0.1 rad, the pressures within
    -1 MPa and twice the relief pressure), or wide bounds that only a garbled value leaves."""
    model = controller_params(scenario)
    if signal == "joint":
        lo, hi = physics.joint_range(model.arm, model.cylinder)
        return np.array([lo - 0.1, -10.0]), np.array([hi + 0.1, 10.0])
    if signal == "pressures":
        return np.full(2, -1e6), np.full(2, 2 * model.cylinder.relief_pressure_pa)
    bounds = {"body_pose": [1e4, 1e3, 1.5], "body_velocity": [50.0, 50.0, 10.0],
              "spool": [2.0, 1e4], "body_acceleration": [1e3, 1e3, 1e3]}
    high = np.asarray(bounds.get(signal, [1e3] * size), float)
    high = np.broadcast_to(high if high.size == size else high[:1], (size,))
    return -high, high.copy()
