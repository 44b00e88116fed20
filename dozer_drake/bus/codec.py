"""LeafSystems that turn the machine's and the controller's vector ports into LCM messages and
back, for `LcmPublisherSystem` and `LcmSubscriberSystem` (pydrake.systems.lcm)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.bus.dozer_lcm import signal_t, valve_command_t


def to_utime(t: float) -> int:
    """Simulated time (s) as an LCM time stamp (integer microseconds)."""
    return int(round(t * 1e6))


def from_utime(utime: int) -> float:
    """An LCM time stamp (integer microseconds) as simulated time (s): `to_utime`'s inverse."""
    return 1e-6 * utime


def message_stamp(message) -> list[float]:
    """[sequence, time (s)] of a dozer_lcm message (the stamp ports of the decoders)."""
    return [message.sequence, from_utime(message.utime)]


def sample_index(t: float, period_s: float) -> int:
    """The sequence number of the sample at t of a signal sampled every period_s from t = 0:
    1, 2, ..."""
    return int(math.floor(t / period_s + 0.5)) + 1


class SignalEncoder(LeafSystem):
    """One vector signal as a `signal_t`, stamped with the time and its sample's number.

    Input ports:
      value: the signal (size values).
    Output ports:
      message: a dozer_lcm.signal_t (utime: now; sequence: the sample's number, counting
        samples of period_s from t = 0).
    """

    def __init__(self, size: int, period_s: float):
        super().__init__()
        self._period_s = period_s
        self._value = self.DeclareVectorInputPort("value", size)
        self.DeclareAbstractOutputPort("message", lambda: AbstractValue.Make(signal_t()),
                                       self._calc)

    def _calc(self, context, output):
        message = signal_t()
        t = context.get_time()
        message.utime = to_utime(t)
        message.sequence = sample_index(t, self._period_s)
        message.value = [float(v) for v in self._value.Eval(context)]
        message.size = len(message.value)
        output.set_value(message)


class SignalDecoder(LeafSystem):
    """A received `signal_t` as vector ports.

    Input ports:
      message: a dozer_lcm.signal_t (the subscriber's latest).
    Output ports:
      value: its values (size); zeros before the first message (sequence 0), NaN if the
        message has another size (a garbled message reads as invalid, not as a number).
      stamp: [sequence, time (s)] of that message.
    """

    def __init__(self, size: int):
        super().__init__()
        self._size = size
        self._message = self.DeclareAbstractInputPort("message",
                                                      AbstractValue.Make(signal_t()))
        self.DeclareVectorOutputPort("value", size, self._calc_value)
        self.DeclareVectorOutputPort("stamp", 2, self._calc_stamp)

    def _calc_value(self, context, output: BasicVector):
        message = self._message.Eval(context)
        if message.sequence == 0:
            output.SetFromVector(np.zeros(self._size))
        elif message.size != self._size:
            output.SetFromVector(np.full(self._size, math.nan))
        else:
            output.SetFromVector(message.value)

    def _calc_stamp(self, context, output: BasicVector):
        message = self._message.Eval(context)
        output.SetFromVector(message_stamp(message))


class CommandEncoder(LeafSystem):
    """The controller's command message ports (`build.machine.COMMAND_INPUTS`) as a
    `valve_command_t`.

    Input ports:
      command_plan: the plan (plan_size).
      command_stamp: [sequence, time (s)] of the sample that computed it.
      command_reference: the reference tracked then (2).
      command_checksum: its CRC-32 (`systems.command_stamp.command_checksum`).
    Output ports:
      message: a dozer_lcm.valve_command_t.
    """

    def __init__(self, plan_size: int = 1):
        super().__init__()
        self._plan = self.DeclareVectorInputPort("command_plan", plan_size)
        self._stamp = self.DeclareVectorInputPort("command_stamp", 2)
        self._reference = self.DeclareVectorInputPort("command_reference", 2)
        self._checksum = self.DeclareVectorInputPort("command_checksum", 1)
        self.DeclareAbstractOutputPort("message",
                                       lambda: AbstractValue.Make(valve_command_t()),
                                       self._calc)

    def _calc(self, context, output):
        message = valve_command_t()
        sequence, sent_s = self._stamp.Eval(context)
        message.utime = to_utime(sent_s)
        message.sequence = int(sequence)
        message.plan = [float(u) for u in self._plan.Eval(context)]
        message.size = len(message.plan)
        message.reference = [float(v) for v in self._reference.Eval(context)]
        checksum = self._checksum.Eval(context)[0]
        # A NaN checksum (no valid stamp yet) goes as -1, which no CRC-32 is.
        message.checksum = int(checksum) if math.isfinite(checksum) else -1
        output.set_value(message)


class CommandDecoder(LeafSystem):
    """A received `valve_command_t` as the machine's command message ports (`build.machine.
    COMMAND_INPUTS`); before the first message, sequence 0 (the valve driver acts on none).

    Input ports:
      message: a dozer_lcm.valve_command_t.
    Output ports:
      command_plan: its plan (plan_size); zeros before the first message, NaN if the message
        has another size (invalid to the driver).
      command_stamp: [sequence, time (s)].
      command_reference: the reference it carries (2).
      command_checksum: its checksum.
      valve_command: the plan's first command, u for now (the machine process logs it as the
        command the controller sent).
    """

    def __init__(self, plan_size: int = 1):
        super().__init__()
        self._size = plan_size
        self._message = self.DeclareAbstractInputPort(
            "message", AbstractValue.Make(valve_command_t()))
        self.DeclareVectorOutputPort("command_plan", plan_size, self._calc_plan)
        self.DeclareVectorOutputPort("command_stamp", 2, self._calc_stamp)
        self.DeclareVectorOutputPort(
            "command_reference", 2,
            lambda context, out: out.SetFromVector(self._message.Eval(context).reference))
        self.DeclareVectorOutputPort(
            "command_checksum", 1,
            lambda context, out: out.SetAtIndex(0, float(self._message.Eval(context).checksum)))
        self.DeclareVectorOutputPort(
            "valve_command", 1,
            lambda context, out: out.SetAtIndex(0, self._plan(context)[0]))

    def _plan(self, context) -> np.ndarray:
        message = self._message.Eval(context)
        if message.sequence == 0:
            return np.zeros(self._size)
        if message.size != self._size:
            return np.full(self._size, math.nan)
        return np.asarray(message.plan, float)

    def _calc_plan(self, context, output: BasicVector):
        output.SetFromVector(self._plan(context))

    def _calc_stamp(self, context, output: BasicVector):
        message = self._message.Eval(context)
        output.SetFromVector(message_stamp(message))
