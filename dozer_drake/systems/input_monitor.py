"""InputMonitor: checks one controller input's messages (age, sequence, NaN, range, a frozen
value) and flags it; FaultSupervisor: from the flags and the NMPC's solve records, the
controller's fault state, and centre once a fault has lasted too long.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from dozer_drake.control.records import FIELD_NAMES, RECORD_SIZE
from dozer_drake.fault_settings import FaultHandling

OK, GAP, STALE, NAN, RANGE, FROZEN, SOLVER, PEER_LOST, JUMP = range(9)
"""Fault codes. GAP (messages missing between two checks) is reported, the newest message
still used; STALE (no message younger than the age limit, or none yet), NAN, RANGE and FROZEN
make the input invalid (coasted), and so does JUMP (a value off what its own rate predicts
from the last valid one); SOLVER: failed solves in a row; PEER_LOST: every input stale at
once (the machine is gone)."""

CODE_NAMES = ("ok", "gap", "stale", "nan", "range", "frozen", "solver_failure", "peer_lost",
              "jump")

INVALID = (STALE, NAN, RANGE, FROZEN, JUMP)

ACCELERATION_BOUND = 1.0
"""How the jump check's tolerance grows with the time since the last valid value (its unit
per s^2; rad/s^2 for the joint), so that a value that comes back after a long fault is taken
again. Not the arm's own bound (it accelerates at up to ~10 rad/s^2): the trapezoid of the rate
is near exact between two checks. A 0.05 rad spike stays caught for 0.28 s: shorter than
fault_handling.coast_s, so an offset that lasts longer is taken again without a safe state
(checking against the model-coasted value instead would hold it; not done)."""


def jump_tolerance(base: float, elapsed_s: float) -> float:
    """How far a value may be from its prediction after elapsed_s since the last valid one."""
    return base + 0.5 * ACCELERATION_BOUND * elapsed_s**2


def predicted(previous: np.ndarray, value: np.ndarray, pair: tuple[int, int],
              elapsed_s: float) -> float:
    """The value pair[0] predicted from the last valid message by the trapezoid of its rate
    pair[1] over elapsed_s."""
    i, j = pair
    return previous[i] + 0.5 * (previous[j] + value[j]) * elapsed_s
"""The codes of an input the controller must not read (it reads the last valid value)."""


def message_code(value: np.ndarray, stamp: np.ndarray, t: float, max_age_s: float,
                 low: np.ndarray, high: np.ndarray) -> int:
    """The code of one message checked at t on its own: STALE (none yet, or older than
    max_age_s), NAN, RANGE (outside [low, high]), else OK."""
    if not stamp[0] >= 1 or not t - stamp[1] <= max_age_s:
        return STALE
    if not np.all(np.isfinite(value)):
        return NAN
    if np.any(value < low) or np.any(value > high):
        return RANGE
    return OK


class InputMonitor(LeafSystem):
    """Validates one controller input and flags it; one job: what reaches the controller is
    valid or the last valid value.

    Its value output passes the input straight through while the message is valid (so a run
    without faults is the run without the monitor), and the last valid value otherwise (the
    input coasts: the controller's filters and NMPC predict from it). At every check (the
    controller's samples, check_period_s) it classifies the message (`message_code`) and
    compares it with the message of the previous check: a sequence that advanced by more than
    check_period_s / period_s is a GAP; with check_freeze, a value repeating bit for bit under
    fresh stamps for settings.freeze_s (from the check that first read it) is FROZEN.

    Input ports:
      value: the signal (size values).
      stamp: [sequence, time (s)] of its message.
      coasted: what the input coasts on while invalid (optional: a `systems.state_coaster`
        model's prediction; unconnected, or not finite, the last valid value).
    Output ports:
      value: the input if valid now, else `coasted` or the last valid value (with rate_pair,
        its value extrapolated on its rate from the last valid check).
      status: [code, since (s): the check that found the current invalid state (NaN: valid)].
    Discrete state: [last valid value (size)], [code, since, sequence at the last check,
      time the value began repeating (NaN: it changed), time of the last valid check (NaN:
      none yet)].
    With rate_pair, a value further from its prediction (`predicted`) than `jump_tolerance`
    (settings.jump_rad) is a JUMP.
    """

    def __init__(self, size: int, period_s: float, check_period_s: float, low, high,
                 settings: FaultHandling, check_freeze: bool,
                 rate_pair: tuple[int, int] | None = None):
        """rate_pair: (value, its rate) indices for the jump check (the joint's [theta1,
        theta1_dot]); None: no jump check."""
        super().__init__()
        self._pair, self._jump = rate_pair, settings.jump_rad
        self._n = size
        self._max_age_s = settings.max_age_periods * period_s
        self._expected_advance = round(check_period_s / period_s)
        self._low = np.broadcast_to(np.asarray(low, float), (size,)).copy()
        self._high = np.broadcast_to(np.asarray(high, float), (size,)).copy()
        self._freeze_s = settings.freeze_s if check_freeze else math.inf
        self._value = self.DeclareVectorInputPort("value", size)
        self._stamp = self.DeclareVectorInputPort("stamp", 2)
        self._coasted = self.DeclareVectorInputPort("coasted", size)
        self._valid = self.DeclareDiscreteState(size)
        self._status = self.DeclareDiscreteState(np.array([OK, math.nan, 0.0, math.nan, math.nan]))
        self.DeclarePeriodicDiscreteUpdateEvent(check_period_s, 0.0, self._check)
        self.DeclareVectorOutputPort("value", size, self._calc_value)
        # The status is the discrete state's: cached on it alone (by default an output is
        # recomputed whenever time moves, i.e. on every derivative evaluation of the plant).
        self.DeclareVectorOutputPort(
            "status", 2, lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._status).get_value()[:2]),
            prerequisites_of_calc={self.xd_ticket()})

    def initialize(self, context) -> None:
        """The last valid value starts as the input's first (so a fault from t = 0 coasts on
        the initial reading, not on zeros)."""
        context.SetDiscreteState(self._valid, self._value.Eval(context))
        status = context.get_discrete_state(self._status).get_value().copy()
        status[4] = context.get_time()
        context.SetDiscreteState(self._status, status)

    def _code(self, context) -> int:
        return message_code(self._value.Eval(context), self._stamp.Eval(context),
                            context.get_time(), self._max_age_s, self._low, self._high)

    def _jumped(self, context, value: np.ndarray) -> bool:
        """Whether the value is further from its prediction from the last valid one than
        `jump_tolerance` (False without a rate pair or a valid value yet)."""
        valid_at = context.get_discrete_state(self._status).GetAtIndex(4)
        if self._pair is None or math.isnan(valid_at):
            return False
        elapsed = context.get_time() - valid_at
        previous = context.get_discrete_state(self._valid).get_value()
        return bool(abs(value[self._pair[0]] - predicted(previous, value, self._pair, elapsed))
                    > jump_tolerance(self._jump, elapsed))

    def _repeat_start(self, context, value: np.ndarray, stamp: np.ndarray) -> float:
        """Since when the value has repeated bit for bit under fresh stamps: the check that
        first read it (NaN: it does not repeat the last valid value)."""
        status = context.get_discrete_state(self._status).get_value()
        if not (stamp[0] > status[2]
                and np.array_equal(value, context.get_discrete_state(self._valid).get_value())):
            return math.nan
        return status[4] if math.isnan(status[3]) else status[3]

    def _frozen(self, context, value: np.ndarray) -> bool:
        """Whether the value has repeated for freeze_s by now (read between the checks too,
        so that the sample that finds a freeze already reads the coasted value)."""
        if self._freeze_s == math.inf:
            return False
        start = self._repeat_start(context, value, self._stamp.Eval(context))
        return context.get_time() - start >= self._freeze_s - 1e-9

    def _check(self, context, discrete_state):
        t = context.get_time()
        value, stamp = self._value.Eval(context), self._stamp.Eval(context)
        _, since, last_sequence, repeating_since, valid_at = context.get_discrete_state(
            self._status).get_value()
        code = self._code(context)
        previous = context.get_discrete_state(self._valid).get_value()
        if code == OK and self._jumped(context, value):
            code = JUMP
        repeat_start = self._repeat_start(context, value, stamp)
        if code == OK and not math.isnan(repeat_start):
            repeating_since = repeat_start
            if t - repeat_start >= self._freeze_s - 1e-9:
                code = FROZEN
        elif code == OK:
            repeating_since = math.nan
        if code == OK and last_sequence >= 1 and stamp[0] - last_sequence > self._expected_advance:
            code = GAP
        if code in INVALID:
            since = t if math.isnan(since) else since
        else:
            since, valid_at = math.nan, t
            discrete_state.get_mutable_vector(self._valid).SetFromVector(value)
        discrete_state.get_mutable_vector(self._status).SetFromVector(
            [code, since, max(stamp[0], last_sequence), repeating_since, valid_at])

    def _calc_value(self, context, output: BasicVector):
        code = context.get_discrete_state(self._status).GetAtIndex(0)
        value = self._value.Eval(context)
        if (code != FROZEN and self._code(context) == OK and not self._jumped(context, value)
                and not self._frozen(context, value)):
            output.SetFromVector(value)
            return
        if self._coasted.HasValue(context):
            coasted = self._coasted.Eval(context)
            if np.all(np.isfinite(coasted)):
                output.SetFromVector(coasted)
                return
        coasted = context.get_discrete_state(self._valid).get_value().copy()
        valid_at = context.get_discrete_state(self._status).GetAtIndex(4)
        if self._pair is not None and not math.isnan(valid_at):
            # The blade keeps moving under the controller's commands: the angle coasts on its
            # last valid rate (a held angle would have the NMPC chase a blade that moved).
            i, j = self._pair
            coasted[i] += coasted[j] * (context.get_time() - valid_at)
        output.SetFromVector(coasted)


FALLBACK, TIME_S = FIELD_NAMES.index("fallback"), FIELD_NAMES.index("time_s")


class _Decision(NamedTuple):
    """The supervisor's decision but for the coasting clock: the fault code and input index,
    whether the failed solves alone make it safe, the failed solves in a row, and when each
    invalid input became invalid (safe once the latest sample is settings.coast_s past one)."""

    code: int = OK
    index: int = -1
    safe: bool = False
    fallbacks: float = 0.0
    invalid_since: tuple[float, ...] = ()


def consecutive_fallbacks(record: np.ndarray, counted: np.ndarray) -> float:
    """Failed solves in a row up to this record, given counted = [count, time of the last
    record counted] (a record is counted once, whenever it is read)."""
    time_s = record[TIME_S]
    if math.isnan(time_s) or time_s == counted[1]:
        return float(counted[0])
    return float(counted[0] + 1) if record[FALLBACK] else 0.0


class FaultSupervisor(LeafSystem):
    """The controller's fault state and its safe state.

    Safe (the command replaced by centre, 0) while an input has been invalid (coasted) for
    settings.coast_s or longer (every input stale, PEER_LOST, included: a short outage of the
    whole bus is coasted through), or while more than settings.max_fallback_samples solves
    in a row have failed; otherwise the command passes unchanged. Decisions are taken at the
    controller's samples (sample_time_s), where the command changes anyway.

    Input ports:
      <name>_status: each monitored input's InputMonitor status [code, since (s)]; one per
        name, each optional (unconnected: an input the controller does not read).
      command: the controller's command (normalised).
      solve_record: the NMPC's latest SolveRecord vector (NMPC only).
    Output ports:
      command: the command to send: centre in the safe state.
      fault: [code (the worst now: PEER_LOST, an input's code, SOLVER, OK), input index (in
        `names`; -1: none or the solver), safe (1: centre commanded), fallbacks in a row].
    Discrete state: [fallbacks in a row, time of the last record counted].
    """

    def __init__(self, names: list[str], settings: FaultHandling, sample_time_s: float,
                 nmpc: bool):
        super().__init__()
        self.names = list(names)
        self._coast_s, self._max_fallbacks = settings.coast_s, settings.max_fallback_samples
        self._ts = sample_time_s
        self._status = [self.DeclareVectorInputPort(f"{name}_status", 2) for name in names]
        self._command = self.DeclareVectorInputPort("command", 1)
        self._record = self.DeclareVectorInputPort("solve_record", RECORD_SIZE) if nmpc else None
        self._counted = self.DeclareDiscreteState(np.array([0.0, math.nan]))
        if nmpc:
            self.DeclarePeriodicDiscreteUpdateEvent(sample_time_s, 0.0, self._count)
        # Everything but the coasting clock, cached on what it reads: the statuses and the
        # solve record are discrete state upstream, so this runs at the samples, not on every
        # derivative evaluation of the plant (the valve driver reads the command on each).
        sources = {self.xd_ticket(), *(port.ticket() for port in self._status)}
        if nmpc:
            sources.add(self._record.ticket())
        self._decision = self.DeclareCacheEntry(
            "decision", ValueProducer(allocate=lambda: AbstractValue.Make(_Decision()),
                                      calc=self._calc_decision),
            prerequisites_of_calc=sources)
        # The outputs read the time too (the latest sample's, for the coasting clock): a
        # decision taken at t_k uses t_k even before that instant's updates.
        timed = {self.time_ticket(), self._decision.ticket()}
        self.DeclareVectorOutputPort("command", 1, self._calc_command,
                                     prerequisites_of_calc=timed | {self._command.ticket()})
        self.DeclareVectorOutputPort("fault", 4, self._calc_fault, prerequisites_of_calc=timed)

    def _fallbacks(self, context) -> float:
        if self._record is None:
            return 0.0
        return consecutive_fallbacks(self._record.Eval(context),
                                     context.get_discrete_state(self._counted).get_value())

    def _count(self, context, discrete_state):
        record = self._record.Eval(context)
        discrete_state.get_mutable_vector(self._counted).SetFromVector(
            [self._fallbacks(context), record[TIME_S] if not math.isnan(record[TIME_S])
             else context.get_discrete_state(self._counted).GetAtIndex(1)])

    def _calc_decision(self, context, value: AbstractValue):
        # Which status inputs are wired is fixed once the diagram is built; an unconnected
        # one is an input the controller does not read.
        connected = [i for i, port in enumerate(self._status) if port.HasValue(context)]
        statuses = [(OK, math.nan)] * len(self._status)
        for i in connected:
            statuses[i] = self._status[i].Eval(context)
        fallbacks = self._fallbacks(context)
        code, index = (SOLVER, -1) if fallbacks > 0 else (OK, -1)
        worst_since = math.inf
        invalid_since = []
        for i, (input_code, since) in enumerate(statuses):
            if input_code in INVALID:
                invalid_since.append(since)
                if since < worst_since:
                    code, index, worst_since = int(input_code), i, since
            elif input_code != OK and code in (OK, SOLVER):
                code, index = int(input_code), i
        read = [statuses[i] for i in connected]
        if read and all(status[0] == STALE for status in read):
            code = PEER_LOST
        value.set_value(_Decision(code, index, fallbacks > self._max_fallbacks, fallbacks,
                                  tuple(invalid_since)))

    def _safe(self, context, decision: _Decision) -> bool:
        if decision.safe or not decision.invalid_since:
            return decision.safe
        # The latest sample: a decision changes only where the command does.
        t_k = self._ts * math.floor(context.get_time() / self._ts + 1e-9)
        return any(t_k - since >= self._coast_s - 1e-9 for since in decision.invalid_since)

    def fault(self, context) -> np.ndarray:
        """The fault output's value."""
        decision = self._decision.Eval(context)
        return np.array([decision.code, decision.index, float(self._safe(context, decision)),
                         decision.fallbacks])

    def _calc_fault(self, context, output: BasicVector):
        output.SetFromVector(self.fault(context))

    def _calc_command(self, context, output: BasicVector):
        safe = self._safe(context, self._decision.Eval(context))
        output.SetAtIndex(0, 0.0 if safe else self._command.Eval(context).item(0))
