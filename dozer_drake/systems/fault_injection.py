"""FaultInjector: the faults of `Scenario.faults` acting on one signal's messages where they cross
from one half of the diagram to the other; SampleStamp: the stamp an in-process signal carries.

A message is [value (n), sequence, time (s)]: what an LCM subscriber holds (`bus.codec`), or in
one process a signal with the stamp of its sample (`SampleStamp`). The injector sits on the
receiving side (the controller's inputs, the machine's command inputs), in-process and in the
two LCM processes alike, so a fault acts the same in both.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.fault_settings import (
    MessageCorrupt,
    MessageDelay,
    MessageLoss,
    MessageRepeat,
    SensorDropout,
    SensorFreeze,
    SensorNan,
    SensorSpike,
)

SEQUENCE, TIME = 0, 1
"""The fields of a stamp [sequence, time (s)]."""


def sample_stamp(t: float, period_s: float) -> list[float]:
    """[sequence, time] of the latest sample at or before t of a signal sampled every period_s
    from t = 0: sample j (from 1) taken at (j - 1) period_s, as `bus.codec.sample_index`
    numbers a published one."""
    j = math.floor(t / period_s + 1e-9)
    return [float(j + 1), j * period_s]


def draw(seed: int, stream: int, entry: int, sequence: float) -> float:
    """A uniform number in [0, 1) for one message (a counter-based draw: the same seed, signal
    stream, fault entry and message sequence give the same number in any run)."""
    return float(np.random.default_rng([seed, stream, entry, int(sequence)]).random())


class SampleStamp(LeafSystem):
    """The stamp of an in-process signal sampled every period_s (`sample_stamp`): what the LCM
    encoder writes into each message (`bus.codec.SignalEncoder`).

    Output ports:
      stamp: [sequence, time (s)] of the latest sample.
    """

    def __init__(self, period_s: float):
        super().__init__()
        self._period_s = period_s
        self.DeclareVectorOutputPort(
            "stamp", 2, lambda context, output: output.SetFromVector(
                sample_stamp(context.get_time(), self._period_s)))


def delivered(raw: np.ndarray, last: np.ndarray, faults: list, seed: int, stream: int,
              history: np.ndarray | None, period_s: float) -> np.ndarray:
    """The message [value, sequence, time] delivered for the raw one when `faults` (each
    (entry number, fault), all active at the raw message's time) act on it; last: the message
    delivered before (an empty one has sequence 0); history: earlier raw messages (rows), for
    a delay."""
    message = raw
    n = raw.size - 2
    for _, fault in faults:
        if isinstance(fault, MessageDelay) and history is not None:
            wanted = raw[n + SEQUENCE] - max(1, round(fault.delay_s / period_s))
            rows = history[history[:, n + SEQUENCE] == wanted]
            message = rows[0] if len(rows) else last
    for entry, fault in faults:
        lost = (isinstance(fault, (SensorDropout, MessageRepeat))
                or (isinstance(fault, MessageLoss)
                    and draw(seed, stream, entry, raw[n + SEQUENCE]) < fault.probability))
        if lost:  # nothing new arrives: the receiver holds the last message
            return last
    message = message.copy()
    for entry, fault in faults:
        if isinstance(fault, SensorFreeze) and last[n + SEQUENCE] >= 1:
            message[:n] = last[:n]
        elif isinstance(fault, SensorNan):
            message[:n] = math.nan
        elif isinstance(fault, SensorSpike) and fault.index < n:
            message[fault.index] += fault.magnitude
        elif (isinstance(fault, MessageCorrupt) and fault.index < n
              and draw(seed, stream, entry, raw[n + SEQUENCE]) < fault.probability):
            message[fault.index] = fault.value
    return message


class FaultInjector(LeafSystem):
    """The faults that act on one signal (`fault_settings.SIGNAL_FAULTS`), on its messages.

    Without a fault active at the current message's time the message passes unchanged (value
    and stamp, straight through). In a fault's window, the message delivered is `delivered`'s:
    a dropout, a loss or a repetition delivers the last message again (as an LCM subscriber
    holds its latest), a freeze the last value with the new stamp, a NaN burst, a spike or a
    corruption the new message with its values changed, a delay the message sent delay_s
    before. The last delivered message (and, for a delay, the recent raw ones) is discrete
    state, updated at every message (period_s); the loss and corruption draws are
    counter-based (`draw`), so the output does not depend on when it is evaluated.

    Input ports:
      value: the signal (size values).
      stamp: [sequence, time (s)] of its message.
    Output ports:
      value: the value delivered.
      stamp: its stamp.
    Discrete state: the last delivered message [value, sequence, time] (sequence 0: none);
      with a delay, the last raw messages (rows).
    """

    def __init__(self, size: int, period_s: float, faults: list, seed: int, stream: int):
        """faults: (entry number in Scenario.faults, fault) pairs acting on this signal."""
        super().__init__()
        self._n, self._period_s = size, period_s
        self._faults, self._seed, self._stream = list(faults), int(seed), int(stream)
        self._value = self.DeclareVectorInputPort("value", size)
        self._stamp = self.DeclareVectorInputPort("stamp", 2)
        self._last = self.DeclareDiscreteState(size + 2)
        delays = [f.delay_s for _, f in self._faults if isinstance(f, MessageDelay)]
        self._depth = (max(1, round(max(delays) / period_s)) + 2) if delays else 0
        if self._depth:
            self._history = self.DeclareDiscreteState(self._depth * (size + 2))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("value", size, self._calc_value)
        self.DeclareVectorOutputPort("stamp", 2, self._calc_stamp)

    def _raw(self, context) -> np.ndarray:
        return np.concatenate([self._value.Eval(context), self._stamp.Eval(context)])

    def _active(self, raw: np.ndarray) -> list:
        t = raw[self._n + TIME]
        return [(entry, f) for entry, f in self._faults if f.active(t)]

    def _history_rows(self, context) -> np.ndarray | None:
        if not self._depth:
            return None
        return context.get_discrete_state(self._history).get_value().reshape(
            self._depth, self._n + 2)

    def _message(self, context) -> np.ndarray:
        raw = self._raw(context)
        active = self._active(raw)
        if not active:
            return raw
        last = context.get_discrete_state(self._last).get_value()
        return delivered(raw, last, active, self._seed, self._stream,
                         self._history_rows(context), self._period_s)

    def _update(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._last).SetFromVector(self._message(context))
        if self._depth:
            rows = self._history_rows(context)
            raw = self._raw(context)
            if rows[-1, self._n + SEQUENCE] != raw[self._n + SEQUENCE]:
                rows = np.vstack([rows[1:], raw])
            discrete_state.get_mutable_vector(self._history).SetFromVector(rows.ravel())

    def _calc_value(self, context, output: BasicVector):
        output.SetFromVector(self._message(context)[:self._n])

    def _calc_stamp(self, context, output: BasicVector):
        output.SetFromVector(self._message(context)[self._n:])
