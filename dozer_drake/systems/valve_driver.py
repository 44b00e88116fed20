"""ValveDriver: the machine's valve driver between the bus and the valve's pilot stage.

It decides what spool command the valve gets from the commands it receives: the latest valid
one while it is fresh, centre (the valve's safe state: the blade holds) when none is fresh, in
its start-up interval, and when the command would drive the blade further out of its band
around the controller's reference.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model import kinematics, physics
from dozer_drake.parameters import MachineParams, ValveDriverSettings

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


def valid_command(command: float, stamp: np.ndarray) -> bool:
    """A command the driver may act on: a finite command in the controller's range [-1, 1]
    (a garbled one reads as anything), a finite time stamp, and a sequence number >= 1 (0 is
    the empty message a subscriber holds before any arrives)."""
    # math.isfinite per element, not np.all(np.isfinite(...)): called on every derivative
    # evaluation, where numpy's reductions on two elements cost more than the driver's logic.
    return bool(math.isfinite(command) and abs(command) <= 1.0 and math.isfinite(stamp[SEQUENCE])
                and math.isfinite(stamp[SENT_S]) and stamp[SEQUENCE] >= 1)


class ValveDriver(LeafSystem):
    """The valve driver (Drake's iiwa driver is the model: keep the latest command, refuse
    commands at start-up, a safe state when they stop).

    Its output is the command it was sent, passed straight through while that command is valid
    (`valid_command`), fresh and allowed; so, with a controller that sends one every sample
    time, the valve sees exactly the controller's commands. Otherwise:
      - a non-finite or out-of-range command or stamp is ignored: the driver acts on the latest valid command
        it latched (discrete state, sampled at the controller's sample times);
      - stale (its stamp older than the watchdog time, settings.watchdog_periods sample times,
        on the machine's clock): the command ramps linearly to centre over settings.ramp_s and
        stays there until a fresh command arrives;
      - in the first settings.startup_s of the driver's time: centre;
      - outside the band: if the edge is more than settings.band_m (world elevation at the
        body's pitch) from where theta1_ref would put it, a command that moves it further
        away is replaced by centre (commands back towards the reference pass).
    The watchdog compares the stamp with the machine's clock: the two processes share one
    clock (the controller steps on the machine's sensor stamps, `apps.controller_process`).

    Input ports:
      command: the valve command u (normalised; the valve saturates it to [-1, 1]).
      command_stamp: [sequence (1, 2, ...), sent time (s)] of that command.
      command_reference: [theta1_ref (rad), the controller's second reference value] the
        controller tracked when it sent the command (only theta1_ref is read).
      joint_state: the machine's own [theta1 (rad), theta1_dot (rad/s)].
      body_pose: the machine's own [x (m), z (m), pitch (rad)].
    Output ports:
      spool_command: the command for the valve's pilot stage (normalised).
    Discrete state: the latest valid [command, sequence, sent time (s), theta1_ref (rad)]
      (sequence 0: none yet).
    """

    def __init__(self, settings: ValveDriverSettings, machine: MachineParams,
                 sample_time_s: float):
        super().__init__()
        self._watchdog_s = settings.watchdog_periods * sample_time_s
        self._ramp_s = settings.ramp_s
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
        self._command = self.DeclareVectorInputPort("command", 1)
        self._stamp = self.DeclareVectorInputPort("command_stamp", 2)
        self._reference = self.DeclareVectorInputPort("command_reference", 2)
        self._joint = self.DeclareVectorInputPort("joint_state", 2)
        self._pose = self.DeclareVectorInputPort("body_pose", 3)
        self._latched = self.DeclareDiscreteState(4)
        # The latch samples at the controller's sample times, when commands change anyway: a
        # per-step event would change the integrator's steps (and so every result).
        self.DeclarePeriodicDiscreteUpdateEvent(sample_time_s, 0.0, self._latch)
        self.DeclareVectorOutputPort("spool_command", 1, self._calc_spool_command)

    @property
    def watchdog_s(self) -> float:
        """The watchdog time (s)."""
        return self._watchdog_s

    def _received(self, context) -> tuple[float, np.ndarray, float] | None:
        """The command to act on: (u, stamp, theta1_ref), the input's if valid, else the
        latched one; None if there is none."""
        # Python floats (item, tolist), not numpy scalars: this runs on every derivative
        # evaluation, where numpy scalar arithmetic costs more than the logic.
        u = self._command.Eval(context).item(0)
        stamp = self._stamp.Eval(context).tolist()
        if valid_command(u, stamp):
            return u, stamp, self._reference.Eval(context).item(0)
        latched = context.get_discrete_state(self._latched).get_value()
        if latched[1] < 1:
            return None
        return latched[0], latched[1:3], latched[3]

    def _latch(self, context, discrete_state):
        u = self._command.Eval(context)[0]
        stamp = self._stamp.Eval(context)
        if valid_command(u, stamp):
            reference = self._reference.Eval(context)[0]
            discrete_state.get_mutable_vector(self._latched).SetFromVector(
                [u, stamp[SEQUENCE], stamp[SENT_S], reference])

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

    def _calc_spool_command(self, context, output: BasicVector):
        t = context.get_time()
        received = None if t < self._startup_s else self._received(context)
        if received is None:
            output.SetAtIndex(0, 0.0)
            return
        u, stamp, theta1_ref = received
        u *= watchdog_gain(t - stamp[SENT_S], self._watchdog_s, self._ramp_s)
        if u != 0.0 and self._away_from_band(context, u, theta1_ref):
            u = 0.0
        output.SetAtIndex(0, u)
