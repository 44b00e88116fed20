"""What the controller sends with each valve command (`CommandStamp`): the plan of commands from
its sample on, a sequence number and the time of that sample, the reference it tracked, and a
checksum over all of it (`command_checksum`); ISO 19014-4's remedies for lost,
repeated, late and garbled messages are a sequence counter, a time stamp and a CRC."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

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
    little-endian int64, then the reference and the plan as little-endian float64. A value
    that cannot be an integer (a garbled sequence or time) gives NaN, which matches nothing."""
    return plan_checksum(plan, header_checksum(reference, sequence, time_s))


def header_checksum(reference, sequence: float, time_s: float) -> float:
    """The CRC-32 of the payload up to the plan (`command_checksum`), which the plan's bytes
    continue: what a message holds from one sample to the next. NaN for a garbled stamp."""
    if not (math.isfinite(sequence) and math.isfinite(time_s)):
        return math.nan
    # One struct.pack of Python floats: numpy's tobytes costs several times as much, on every
    # derivative evaluation.
    return float(zlib.crc32(struct.pack("<qq2d", int(sequence), to_utime(time_s),
                                        *reference)))


def plan_checksum(plan, header: float) -> float:
    """`command_checksum` from the header's (`header_checksum`) and the plan."""
    if math.isnan(header):
        return math.nan
    return float(zlib.crc32(struct.pack(f"<{len(plan)}d", *plan), int(header)))


def command_message(plan, sequence: float, time_s: float,
                    reference=(math.nan, 0.0)) -> dict[str, list[float]]:
    """The values of a valid command message's ports (`MESSAGE_PORTS`), its checksum computed:
    for a source that stands in for the controller (a test, a benchmark). The default reference
    is none (NaN: the valve driver's band off)."""
    plan, reference = [float(u) for u in plan], [float(r) for r in reference]
    return {"command_plan": plan, "command_stamp": [float(sequence), float(time_s)],
            "command_reference": reference,
            "command_checksum": [command_checksum(plan, reference, sequence, time_s)]}


class CommandStamp(LeafSystem):
    """The command message the controller sends (`MESSAGE_PORTS`), one per sample time Ts (the
    NMPC's update times, so that stamp and command change at the same instants): the plan
    (centre throughout in the safe state), counted and stamped, with the reference tracked and
    a checksum over all of it. One system, so that the valve driver's read of the message on
    every derivative evaluation costs one calculation of the plan.

    Input ports:
      planned: the controller's commands for its latest sample and the next ones (size
        plan_size; the first is the one it holds now: `NmpcController`'s planned_commands, or
        the test law's command alone).
      fault: the fault supervisor's [code, input, safe, fallbacks] (only safe is read: its
        command is centre then, `systems.input_monitor.FaultSupervisor`).
      reference: [theta1_ref (rad), a second reference value] the controller tracks now (the
        previewer's reference_now, or the test law's joint reference).
    Output ports:
      command_plan: planned, or all centre in the safe state (its first is the supervisor's
        command: planned[0] passed, or centre).
      command_stamp: [sequence, sent time (s)]: sample k (t_k = (k - 1) Ts) gives [k, t_k].
      command_reference: the reference sampled at t_k.
      command_checksum: `command_checksum` of the plan as it is now, the stamp and the
        reference (computed, not held: the plan is held by the controller, and a command
        released between samples changes the message it is in).
    Discrete state: [sequence, sent time, reference (2)], all zero before the first sample
      (sequence 0: no command yet).
    """

    def __init__(self, sample_time_s: float, plan_size: int = 1):
        super().__init__()
        self._planned = self.DeclareVectorInputPort("planned", plan_size)
        self._fault = self.DeclareVectorInputPort("fault", 4)
        self._reference = self.DeclareVectorInputPort("reference", 2)
        self._stamp = self.DeclareDiscreteState(2)
        self._held_reference = self.DeclareDiscreteState(2)
        self.DeclarePeriodicDiscreteUpdateEvent(sample_time_s, 0.0, self._update)
        self._plan = self.DeclareVectorOutputPort("command_plan", plan_size, self._calc_plan)
        self.DeclareStateOutputPort("command_stamp", self._stamp)
        self.DeclareStateOutputPort("command_reference", self._held_reference)
        # The checksum of the stamp and the reference, which change only at the samples:
        # cached on the state, so that each evaluation adds only the plan's bytes.
        self._header = self.DeclareCacheEntry(
            "header_checksum", ValueProducer(allocate=lambda: AbstractValue.Make(0.0),
                                             calc=self._calc_header),
            prerequisites_of_calc={self.xd_ticket()})
        self._checksummed: tuple = (None, math.nan)
        """(the last (plan, header checksum) checksummed, its checksum)."""
        self.DeclareVectorOutputPort("command_checksum", 1, self._calc_checksum)

    def _update(self, context, discrete_state):
        sequence = context.get_discrete_state(self._stamp).GetAtIndex(0)
        discrete_state.get_mutable_vector(self._stamp).SetFromVector(
            [sequence + 1, context.get_time()])
        discrete_state.get_mutable_vector(self._held_reference).SetFromVector(
            self._reference.Eval(context))

    def _calc_plan(self, context, output: BasicVector):
        if self._fault.Eval(context).item(SAFE) > 0:
            output.SetFromVector(np.zeros(output.size()))
        else:
            output.SetFromVector(self._planned.Eval(context))

    def _calc_header(self, context, value: AbstractValue):
        sequence, time_s = context.get_discrete_state(self._stamp).get_value().tolist()
        value.set_value(header_checksum(
            context.get_discrete_state(self._held_reference).get_value().tolist(), sequence,
            time_s))

    def _calc_checksum(self, context, output: BasicVector):
        # Computed on every derivative evaluation (its sources read the time) but a function
        # of the plan and the header only, which change at the samples: remembered by value.
        key = (self._plan.Eval(context).tolist(), self._header.Eval(context))
        if key != self._checksummed[0]:
            self._checksummed = (key, plan_checksum(*key))
        output.SetAtIndex(0, self._checksummed[1])
