"""ValveDriver: the machine's valve driver between the bus and the valve's pilot stage.

It decides what spool command the valve gets from the messages it receives: the element for
now of the newest valid plan while messages keep coming, centre (the valve's safe state: the blade holds) when none is fresh, in
its start-up interval, and when the command would drive the blade further out of its band
around the controller's reference.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model import kinematics, physics
from dozer_drake.parameters import MachineParams, ValveDriverSettings
from dozer_drake.systems.command_stamp import header_checksum, plan_checksum

SEQUENCE, SENT_S = 0, 1
"""The fields of a command's stamp [sequence, sent time (s)]."""


def watchdog_gain(age_s: float, watchdog_s: float, ramp_s: float) -> float:
    """The factor on the last valid command at that command's age: 1 while age <= watchdog_s,
    then a linear ramp to 0 over ramp_s (a step with ramp_s = 0), and 0 beyond."""
    late = age_s - watchdog_s
    if late <= 0.0:
        return 1.0
    if late >= ramp_s:
        return 0.0
    return 1.0 - late / ramp_s


def valid_command(plan, stamp, reference, checksum: float) -> bool:
    """A message the driver may act on: every command of its plan finite and in the
    controller's range [-1, 1], a finite time stamp, a sequence number >= 1 (0 is the empty
    message a subscriber holds before any arrives), and its checksum that of its contents
    (`command_checksum`: a value garbled on the way, in range or not, fails it)."""
    # Comparisons per element, not np.all(np.isfinite(...)): numpy's reductions on a few
    # elements cost more than the driver's logic (a NaN fails every comparison).
    if not all(-1.0 <= u <= 1.0 for u in plan):
        return False
    if not (stamp[SEQUENCE] >= 1 and math.isfinite(stamp[SEQUENCE])
            and math.isfinite(stamp[SENT_S])):
        return False
    return checksum == plan_checksum(
        plan, header_checksum(reference, stamp[SEQUENCE], stamp[SENT_S]))


def plan_index(latch_s: float, sent_s: float, sample_time_s: float) -> int:
    """Which element of a plan sent at sent_s the driver plays in the sample period that began
    at latch_s: floor((t - sent) / Ts) on the driver's own sample grid (the stamps are on it:
    round), never before the plan's first."""
    return max(0, round((latch_s - sent_s) / sample_time_s))


LATCH_S, SEEN, ARRIVED_S, HELD = 0, 1, 2, 3
"""The fields of the driver's state: its clock [its latest sample time (s), the sequence of the
latest valid message it saw there, when that message arrived (s)], then (from HELD) the newest
valid message."""


class ValveDriver(LeafSystem):
    """The valve driver (Drake's iiwa driver is the model: keep the latest command, refuse
    commands at start-up, a safe state when they stop).

    Each message carries the controller's plan: the commands u_0, ..., u_{n-1} for the sample
    times t_s + j Ts from its stamp t_s on. The driver plays the element of the newest valid
    message (the highest sequence it has received, `valid_command`) for its own sample period:
    index floor((t - t_s) / Ts) (`plan_index`), held past the plan's end at its last element.
    With a controller that sends a message every sample time, that is element 0 of the latest
    one: the valve sees exactly the controller's commands. Otherwise:
      - a lost message: the driver goes on with the plan it holds, element after element;
      - a late message (an older stamp): played at the element for now, not from its start;
        one older than the plan held is not played at all;
      - an invalid message (out of range, non-finite, or its checksum wrong: garbled on the
        way) is ignored: the driver goes on with the plan it holds (latched at the
        controller's sample times, in discrete state);
      - watchdog (settings.watchdog_from "arrival", the default): when no valid message has
        arrived for settings.watchdog_periods sample times (a controller or a link that has
        stopped), or when the element it plays began that long ago (a plan run out, or a
        message older than its plan), the command ramps linearly to centre over
        settings.ramp_s and stays there until a fresh message arrives. A message arrives, on
        the driver's clock, at its stamp or at the driver's latest sample time before it was
        seen, whichever is later: so in one process, and over a bus faster than a sample
        time, a message every sample is the stamp's age, and the watchdog's timing is that of
        the stamp alone. With watchdog_from "plan", only the element's start counts: the
        newest plan plays to its end and its last element for the watchdog time;
      - in the first settings.startup_s of the driver's time: centre;
      - outside the band: if the edge is more than settings.band_m (world elevation at the
        body's pitch) from where theta1_ref would put it, a command that moves it further
        away is replaced by centre (commands back towards the reference pass).
    The driver's clock is the machine's: the two processes share one (the controller steps on
    the machine's sensor stamps, `apps.controller_process`).

    Input ports (`command_stamp.MESSAGE_PORTS`):
      command_plan: the plan [u_0, ..., u_{n-1}] (normalised; the valve saturates to [-1, 1]).
      command_stamp: [sequence (1, 2, ...), sent time (s)] of that message.
      command_reference: [theta1_ref (rad), the controller's second reference value] the
        controller tracked when it sent it (only theta1_ref is read).
      command_checksum: the message's CRC-32 (`command_checksum`).
      joint_state: the machine's own [theta1 (rad), theta1_dot (rad/s)].
      body_pose: the machine's own [x (m), z (m), pitch (rad)].
    Output ports:
      spool_command: the command for the valve's pilot stage (normalised).
      plan_element: the index of the plan element it plays (0: the newest message's first, as
        with a message every sample; more: a message lost, late or refused), -1 with none.
    Discrete state: the clock [LATCH_S, SEEN, ARRIVED_S], then the newest valid message
      [plan (n), sequence, sent time (s), theta1_ref (rad)] (sequence 0: none yet).
    """

    def __init__(self, settings: ValveDriverSettings, machine: MachineParams,
                 sample_time_s: float, plan_size: int = 1):
        super().__init__()
        self._n, self._ts = plan_size, sample_time_s
        self._watchdog_s = settings.watchdog_periods * sample_time_s
        self._ramp_s = settings.ramp_s
        self._from_plan = settings.watchdog_from == "plan"
        self._startup_s = settings.startup_s
        self._band_m = settings.band_m
        self._arm = machine.arm
        self._lever_m = float(np.hypot(*machine.arm.edge_position_in_arm_m))
        # The sign of d theta1 / d u: u > 0 opens supply -> piston side (Fig. 3), extending the
        # piston, which turns joint 1 the way the lift geometry says.
        low, high = physics.joint_range(machine.arm, machine.cylinder)
        self._turn_sign = float(np.sign(physics.piston_position(machine.arm, machine.cylinder,
                                                                high)
                                        - physics.piston_position(machine.arm,
                                                                  machine.cylinder, low)))
        self._plan = self.DeclareVectorInputPort("command_plan", plan_size)
        self._stamp = self.DeclareVectorInputPort("command_stamp", 2)
        self._reference = self.DeclareVectorInputPort("command_reference", 2)
        self._checksum = self.DeclareVectorInputPort("command_checksum", 1)
        self._joint = self.DeclareVectorInputPort("joint_state", 2)
        self._pose = self.DeclareVectorInputPort("body_pose", 3)
        # One group (one read per evaluation): the clock, then the newest valid message.
        self._state = self.DeclareDiscreteState(
            np.concatenate([[0.0, 0.0, -math.inf], np.zeros(plan_size + 3)]))
        # The latch samples at the controller's sample times, when commands change anyway: a
        # per-step event would change the integrator's steps (and so every result).
        self.DeclarePeriodicDiscreteUpdateEvent(sample_time_s, 0.0, self._latch)
        self._checked: tuple = (None, False)
        """(the last message checked by `_input`, as its values; whether it was valid)."""
        self.DeclareVectorOutputPort("spool_command", 1, self._calc_spool_command)
        self.DeclareVectorOutputPort("plan_element", 1, self._calc_plan_element)

    @property
    def watchdog_s(self) -> float:
        """The watchdog time (s)."""
        return self._watchdog_s

    def _input(self, context) -> tuple[list, list, float] | None:
        """The input message as (plan, stamp, theta1_ref) if it is valid, else None."""
        # Python floats (tolist), not numpy scalars: this runs on every derivative
        # evaluation, where numpy scalar arithmetic costs more than the logic.
        plan = self._plan.Eval(context).tolist()
        stamp = self._stamp.Eval(context).tolist()
        checksum = self._checksum.Eval(context).item(0)
        reference = self._reference.Eval(context).tolist()
        theta1_ref = reference[0]
        # The check is a pure function of the message's values, which change at the samples
        # only: the last message checked is remembered by value (Drake's cache cannot tell:
        # every input source here reads the time), so the CRC runs once per message. A NaN
        # (no reference) compares as None: NaN equals nothing, itself included.
        key = (plan, stamp, checksum, [r if r == r else None for r in reference])
        if key != self._checked[0]:
            self._checked = (key, valid_command(plan, stamp, reference, checksum))
        if not self._checked[1]:
            return None
        return plan, stamp, theta1_ref

    @staticmethod
    def _arrived_s(message, clock) -> float:
        """When the latest valid message arrived: this input's (valid, not seen at the latest
        sample: it came after that sample, and not before its own stamp), else the clock's."""
        if message is not None and message[1][SEQUENCE] != clock[SEEN]:
            return max(message[1][SENT_S], clock[LATCH_S])
        return clock[ARRIVED_S]

    def _received(self, context) -> tuple[list, list, float, float, float] | None:
        """The message to act on: (plan, stamp, theta1_ref, its sample period's start, when
        the latest valid message arrived): the input's if valid and not older than the held
        one, else the held one; None if there is none."""
        message = self._input(context)
        state = context.get_discrete_state(self._state).get_value().tolist()
        clock, held = state[:HELD], state[HELD:]
        arrived_s = self._arrived_s(message, clock)
        if message is not None and message[1][SEQUENCE] >= held[self._n]:
            return (*message, clock[LATCH_S], arrived_s)
        if held[self._n] < 1:
            return None
        return (held[:self._n], held[self._n:self._n + 2], held[self._n + 2], clock[LATCH_S],
                arrived_s)

    def _latch(self, context, discrete_state):
        message = self._input(context)
        state = context.get_discrete_state(self._state).get_value().tolist()
        clock, held = state[:HELD], state[HELD:]
        seen, arrived_s = clock[SEEN], clock[ARRIVED_S]
        if message is not None:
            plan, stamp, theta1_ref = message
            seen, arrived_s = stamp[SEQUENCE], self._arrived_s(message, clock)
            if stamp[SEQUENCE] > held[self._n]:
                held = [*plan, *stamp, theta1_ref]
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            [context.get_time(), seen, arrived_s, *held])

    def _away_from_band(self, context, u: float, theta1_ref: float) -> bool:
        """Whether u moves the edge further out of the band around theta1_ref's edge."""
        theta1 = self._joint.Eval(context).item(0)
        if not math.isfinite(theta1_ref):
            return False
        if self._lever_m * abs(theta1 - theta1_ref) <= self._band_m:
            return False  # the edge moves at most lever * |d theta1|: inside the band
        pose = self._pose.Eval(context)
        z, z_ref = kinematics.edge_in_world(self._arm, pose, np.array([theta1, theta1_ref]))[:, 1]
        if abs(z - z_ref) <= self._band_m:
            return False
        return u * self._turn_sign * (theta1 - theta1_ref) > 0.0

    def _play(self, context) -> tuple[float, int]:
        """(the spool command, the index of the plan element it plays; -1: none)."""
        t = context.get_time()
        received = None if t < self._startup_s else self._received(context)
        if received is None:
            return 0.0, -1
        plan, stamp, theta1_ref, latch_s, arrived_s = received
        index = min(plan_index(latch_s, stamp[SENT_S], self._ts), self._n - 1)
        # The element's own start: element 0's is the stamp (index * Ts = 0.0 adds nothing).
        began_s = stamp[SENT_S] + index * self._ts
        age_s = t - began_s if self._from_plan else max(t - arrived_s, t - began_s)
        u = plan[index] * watchdog_gain(age_s, self._watchdog_s, self._ramp_s)
        if u != 0.0 and self._away_from_band(context, u, theta1_ref):
            u = 0.0
        return u, index

    def _calc_spool_command(self, context, output: BasicVector):
        output.SetAtIndex(0, self._play(context)[0])

    def _calc_plan_element(self, context, output: BasicVector):
        output.SetAtIndex(0, float(self._play(context)[1]))
