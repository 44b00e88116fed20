"""What the controller sends with each valve command: the plan of commands from its sample on
(`CommandPlan`), a sequence number and the time of that sample, the reference it tracked, and a
checksum over all of it (`CommandStamp`, `command_checksum`); ISO 19014-4's remedies for lost,
repeated, late and garbled messages are a sequence counter, a time stamp and a CRC."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.bus.codec import to_utime

MESSAGE_PORTS = ("command_plan", "command_stamp", "command_reference", "command_checksum")
"""The ports of one command message, in the controller's outputs and the machine's inputs:
the plan [u_0, ..., u_{n-1}] (u_j for the sample time stamp + j Ts), [sequence, time (s)], the
reference [theta1_ref (rad), a second value], the CRC-32 (`command_checksum`)."""

SAFE = 2
"""The safe flag's index in the fault supervisor's `fault` output ([code, input, safe,
fallbacks], `systems.input_monitor.FaultSupervisor`)."""


def command_checksum(plan, reference, sequence: float, time_s: float) -> float:
    """CRC-32 (zlib.crc32: the IEEE 802.3 polynomial) of a command message's payload, as a
    float (exact: it is an unsigned 32-bit integer). The payload's bytes: the sequence and the
    time in integer microseconds (as LCM carries them, `bus.codec.to_utime`), each a
    little-endian int64, then the plan and the reference as little-endian float64. A value that
    cannot be an integer (a garbled sequence or time) gives NaN, which matches nothing."""
    if not (math.isfinite(sequence) and math.isfinite(time_s)):
        return math.nan
    # One struct.pack of Python floats: this runs on every derivative evaluation (the stamp's
    # output and the driver's check), where numpy's tobytes costs several times as much. (Not
    # memoised: a cache keyed on the values would take -0.0 for 0.0, whose bytes differ.)
    values = [*plan, *reference]
    payload = struct.pack(f"<qq{len(values)}d", int(sequence), to_utime(time_s), *values)
    return float(zlib.crc32(payload))


def command_message(plan, sequence: float, time_s: float,
                    reference=(math.nan, 0.0)) -> dict[str, list[float]]:
    """The values of a valid command message's ports (`MESSAGE_PORTS`), its checksum computed:
    for a source that stands in for the controller (a test, a benchmark). The default reference
    is none (NaN: the valve driver's band off)."""
    plan, reference = [float(u) for u in plan], [float(r) for r in reference]
    return {"command_plan": plan, "command_stamp": [float(sequence), float(time_s)],
            "command_reference": reference,
            "command_checksum": [command_checksum(plan, reference, sequence, time_s)]}


class CommandPlan(LeafSystem):
    """The plan a command message carries: the command sent now, then the controller's planned
    commands for the next samples, or centre for all of them in the safe state.

    Input ports:
      command: the command sent now (the fault supervisor's: centre in the safe state).
      planned: the controller's commands for its latest sample and the next ones (size n;
        the first is the one it holds now, `NmpcController`'s planned_commands).
      fault: the fault supervisor's [code, input, safe, fallbacks] (only safe is read).
    Output ports:
      plan: [command, planned[1], ..., planned[n-1]], or [command, 0, ..., 0] when safe.
    """

    def __init__(self, size: int):
        super().__init__()
        self._command = self.DeclareVectorInputPort("command", 1)
        self._planned = self.DeclareVectorInputPort("planned", size)
        self._fault = self.DeclareVectorInputPort("fault", 4)
        self.DeclareVectorOutputPort("plan", size, self._calc_plan)

    def _calc_plan(self, context, output: BasicVector):
        plan = self._planned.Eval(context).copy()
        if self._fault.Eval(context)[SAFE] > 0:
            plan[:] = 0.0
        plan[0] = self._command.Eval(context)[0]
        output.SetFromVector(plan)


class CommandStamp(LeafSystem):
    """Counts and stamps the controller's commands, one per sample time Ts (the NMPC's update
    times, so that stamp and command change at the same instants), and checksums each message.

    Input ports:
      plan: the plan the message carries (size plan_size; `CommandPlan`, or the command alone).
      reference: [theta1_ref (rad), a second reference value] the controller tracks now (the
        previewer's reference_now, or the test law's joint reference).
    Output ports:
      command_stamp: [sequence, sent time (s)]: sample k (t_k = (k - 1) Ts) gives [k, t_k].
      command_reference: the reference sampled at t_k.
      command_checksum: `command_checksum` of the plan as it is now, the stamp and the
        reference (computed from the plan input, not held: the command itself is held by the
        controller, and a command released between samples changes the message it is in).
    Discrete state: [sequence, sent time, reference (2)], all zero before the first sample
      (sequence 0: no command yet).
    """

    def __init__(self, sample_time_s: float, plan_size: int = 1):
        super().__init__()
        self._plan = self.DeclareVectorInputPort("plan", plan_size)
        self._reference = self.DeclareVectorInputPort("reference", 2)
        self._stamp = self.DeclareDiscreteState(2)
        self._held_reference = self.DeclareDiscreteState(2)
        self.DeclarePeriodicDiscreteUpdateEvent(sample_time_s, 0.0, self._update)
        self.DeclareStateOutputPort("command_stamp", self._stamp)
        self.DeclareStateOutputPort("command_reference", self._held_reference)
        self.DeclareVectorOutputPort("command_checksum", 1, self._calc_checksum)

    def _update(self, context, discrete_state):
        sequence = context.get_discrete_state(self._stamp).GetAtIndex(0)
        discrete_state.get_mutable_vector(self._stamp).SetFromVector(
            [sequence + 1, context.get_time()])
        discrete_state.get_mutable_vector(self._held_reference).SetFromVector(
            self._reference.Eval(context))

    def _calc_checksum(self, context, output: BasicVector):
        sequence, time_s = context.get_discrete_state(self._stamp).get_value().tolist()
        output.SetAtIndex(0, command_checksum(
            self._plan.Eval(context).tolist(),
            context.get_discrete_state(self._held_reference).get_value().tolist(), sequence,
            time_s))
