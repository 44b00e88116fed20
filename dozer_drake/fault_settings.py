"""Faults as scenario data (`Scenario.faults`) and the controller's fault handling
(`Scenario.fault_handling`), as typed data.

`faults` is a list of tagged entries (`!SensorDropout {sensor: joint, start_s: 1, end_s: 1.5}`),
each one fault injected at the boundary between the machine and the controller
(`systems.fault_injection.FaultInjector`, `build.faults`) or, for the solver failure, inside the
NMPC. The same entries act in-process and across LCM (`dozer-drake run --lcm`).

No `from __future__ import annotations` here: pydrake's `yaml_load_typed` reads the dataclasses'
annotations as real types.
"""

import math
import typing
from dataclasses import dataclass

from dozer_drake.parameters import _require

SIGNALS = ("joint", "pressures", "body_pose", "body_velocity", "spool", "body_acceleration",
           "ground")
"""The machine's outputs a controller reads (`build.machine.SENSED_SIGNALS` and the exact
ones), each a sensor a fault may name."""

COMMAND = "valve_command"
"""The command channel's name in a message fault (the command with its stamp and reference)."""

PROCESSES = ("controller", "machine")


def _check_window(owner: str, start_s: float, end_s: float) -> None:
    _require(math.isfinite(start_s) and start_s >= 0, f"{owner}.start_s", "a time >= 0 s",
             start_s)
    _require(end_s > start_s, f"{owner}.end_s", f"a time > start_s = {start_s} s (.inf: to the "
             "end)", end_s)


def _check_name(owner: str, field_name: str, value: str, accepted: tuple[str, ...]) -> None:
    _require(value in accepted, f"{owner}.{field_name}", " or ".join(repr(a) for a in accepted),
             value)


@dataclass
class _Window:
    start_s: float = 0.0
    """When the fault begins (s of simulated time), >= 0."""
    end_s: float = math.inf
    """When it ends (s), > start_s; .inf: never."""

    def active(self, t: float) -> bool:
        """Whether the fault acts on a message sampled at t: start_s <= t < end_s, t taken
        to the nearest ns (a stamp decoded from LCM's integer microseconds may fall a hair
        short of the sample time it stands for)."""
        t = round(t, 9)
        return self.start_s <= t < self.end_s


@dataclass
class _SensorFault(_Window):
    sensor: str = "joint"
    """The machine output it acts on (`SIGNALS`)."""

    def __post_init__(self):
        owner = type(self).__name__
        _check_name(owner, "sensor", self.sensor, SIGNALS)
        _check_window(owner, self.start_s, self.end_s)

    @property
    def signal(self) -> str:
        return self.sensor


@dataclass
class SensorDropout(_SensorFault):
    """The sensor sends nothing over the window: the controller keeps the last message it got
    (as an LCM subscriber does), which grows old."""


@dataclass
class SensorFreeze(_SensorFault):
    """The sensor keeps sending, with fresh stamps, the value it read when the window began."""


@dataclass
class SensorNan(_SensorFault):
    """The sensor sends NaN values (fresh stamps) over the window."""


@dataclass
class SensorSpike(_SensorFault):
    """The sensor's value `index` is offset by `magnitude` (its own unit) over the window."""

    index: int = 0
    """Which of the signal's values (0-based)."""
    magnitude: float = 0.05
    """The offset (the value's unit: rad for the joint angle), finite and nonzero."""

    def __post_init__(self):
        super().__post_init__()
        _require(isinstance(self.index, int) and 0 <= self.index < 10000, "SensorSpike.index",
                 "a value index >= 0 within the signal", self.index)
        _require(math.isfinite(self.magnitude) and self.magnitude != 0,
                 "SensorSpike.magnitude", "a finite, nonzero offset", self.magnitude)


@dataclass
class _MessageFault(_Window):
    channel: str = "joint"
    """The signal whose messages it acts on: a sensor (`SIGNALS`) or "valve_command"."""

    def __post_init__(self):
        owner = type(self).__name__
        _check_name(owner, "channel", self.channel, SIGNALS + (COMMAND,))
        _check_window(owner, self.start_s, self.end_s)

    @property
    def signal(self) -> str:
        return self.channel


def _check_probability(owner: str, probability: float) -> None:
    _require(math.isfinite(probability) and 0 < probability <= 1, f"{owner}.probability",
             "a probability in (0, 1]", probability)


@dataclass
class MessageLoss(_MessageFault):
    """Each message in the window is lost with `probability` (drawn per message from the
    scenario's seed, `sensors.seed`, so a run repeats)."""

    probability: float = 0.5
    """In (0, 1]."""

    def __post_init__(self):
        super().__post_init__()
        _check_probability("MessageLoss", self.probability)


@dataclass
class MessageRepeat(_MessageFault):
    """In the window every message is the previous one again (its stamp included): an
    unintended repetition in place of each new message."""


@dataclass
class MessageDelay(_MessageFault):
    """The messages sampled in the window arrive `delay_s` late (a burst of delay): the one
    delivered at t is the one sent at t - delay_s, with its own stamp."""

    delay_s: float = 0.05
    """In (0, 1] s."""

    def __post_init__(self):
        super().__post_init__()
        _require(math.isfinite(self.delay_s) and 0 < self.delay_s <= 1, "MessageDelay.delay_s",
                 "a delay in (0, 1] s", self.delay_s)


@dataclass
class MessageCorrupt(_MessageFault):
    """Each message in the window has its value `index` replaced, with `probability`, by
    `value` (a garbled payload; the stamp is intact)."""

    probability: float = 1.0
    """In (0, 1]."""
    index: int = 0
    """Which of the message's values (0-based; for the command, 0 is u)."""
    value: float = 1.0e6
    """What the garbled value reads (finite: a NaN is `SensorNan`)."""

    def __post_init__(self):
        super().__post_init__()
        _check_probability("MessageCorrupt", self.probability)
        _require(isinstance(self.index, int) and 0 <= self.index < 10000,
                 "MessageCorrupt.index", "a value index >= 0 within the message", self.index)
        _require(math.isfinite(self.value), "MessageCorrupt.value", "a finite value",
                 self.value)


@dataclass
class SolverFailure(_Window):
    """Every NMPC solve in the window fails (as a solver error would): the NMPC applies the
    shifted plan, and after fault_handling.max_fallback_samples of them the controller
    commands centre."""

    def __post_init__(self):
        _check_window("SolverFailure", self.start_s, self.end_s)


@dataclass
class ProcessKill:
    """A process killed at `at_s`: "controller" (no command reaches the valve driver from then
    on) or "machine" (no sensor message reaches the controller from then on). Across LCM
    (`dozer-drake run --lcm`) the process itself exits at that simulated time."""

    process: str = "controller"
    at_s: float = 1.0
    """Simulated time of the kill (s), >= 0."""

    def __post_init__(self):
        _check_name("ProcessKill", "process", self.process, PROCESSES)
        _require(math.isfinite(self.at_s) and self.at_s >= 0, "ProcessKill.at_s",
                 "a time >= 0 s", self.at_s)


Fault = typing.Union[SensorDropout, SensorFreeze, SensorNan, SensorSpike, MessageLoss,
                     MessageRepeat, MessageDelay, MessageCorrupt, SolverFailure, ProcessKill]
"""One fault, tagged in YAML by its class name (`!SensorNan {sensor: joint, ...}`)."""

SIGNAL_FAULTS = (SensorDropout, SensorFreeze, SensorNan, SensorSpike, MessageLoss,
                 MessageRepeat, MessageDelay, MessageCorrupt)
"""The faults that act on one signal's messages (`FaultInjector`)."""


@dataclass
class FaultHandling:
    """What the controller does with faulty inputs and failed solves (`systems.input_monitor`)."""

    max_age_periods: float = 2.5
    """A sensor message older than this many sensor sample periods (sensors.sample_period_s)
    when the controller checks it is stale, in [1, 100]. 2.5: two lost messages in a row
    pass, a third does not."""
    coast_s: float = 0.75
    """How long a faulty input is coasted before the controller commands centre and reports
    its safe state, in [0, 5] s. Coasted: the joint, the pressures and a sensed spool on the
    NMPC's own model from the state read at the last sample (`systems.state_coaster`), the
    body pose on the body's velocity, any other input held.

    0.75 s from a measurement of how far the coasted joint drifts from the truth on the
    trench (the body driving and pitching into it; the model knows nothing of the body's
    accelerations), `diagrams/coasting_drift.py`, the joint's sensor silent over 5 s from 2 s
    or from 5 s (coast_s = 5). With sensors on (their noise reaches the model through the
    pressures it restarts from at every sample) the coasted angle was off the true one (of
    the instant the reading stands for) by at most 0.97 mrad within the bound (19 samples,
    0.76 s: the safe state is decided at the samples; 0.71 within 0.6 s, 1.34 within 1 s),
    3.2 mm of edge at the arm's 3.3 m lever, which with the trench's 1.5 mm of tracking error
    without faults stays within the 5 mm the edge may go below the design. With exact
    sensors less: the model stepped from every logged sample of a run without faults under
    the logged commands (pressures reset to the truth at each sample, as the coaster does)
    drifted by at most 2.6 mm of edge in 19 samples, and 5 s of a silent joint, of NaN
    pressures or of both left the edge within 1.8, 1.6 and 2.3 mm of the design.

    Not within 5 mm under a model off the plant: at two corners of the `realistic` study
    (the model's flow gain and arm mass +10 and +20 %, bulk modulus and overlaps -30 and
    -20 %, and the opposite corner; its sensors, delays and load observer) the coasted angle
    drifted 0.64-0.95 mrad in 0.2 s and 2.2-2.4 in 0.6 s (up to 9.5 mm of edge), and at the
    first a 0.5 s joint dropout at 3 s took the edge 15.3 mm below the design (6.9 mm
    without the fault). A shorter bound is worse there, not better:
    the safe state holds the blade on a body that carries it down (52.9 mm at coast_s = 0.3,
    76.6 mm at 0.2). The faults study's windows (0.5 s) are coasted through without a safe
    state; before (0.2 s, the input held) the trench's edge went 56-76 mm below the
    design."""
    freeze_s: float = 0.08
    """A joint or pressure reading that repeats bit for bit (fresh stamps) this long after the
    controller's check that first read it is frozen, in (0, 5] s; checked with
    sensors.enabled only (their noise never repeats; the exact signals of a simulation may
    hold still). 0.08 s: two checks (Ts apart) that read it again. A false alarm at rest
    needs both pressures (12 bit, 10.3 kPa steps under 50 kPa of noise: each repeats with
    about 6 % probability at a check) to repeat at two checks in a row, about 1e-5 per
    check, and costs two coasted samples. Each sample that reads a frozen joint before it is
    caught is a sample the NMPC plans from a blade that has moved on: at 0.2 s (counted
    from the first repeat) the stationary scenario's edge went 17.9 mm below the design."""
    jump_rad: float = 0.01
    """The joint angle may differ from what its rate predicts from the last valid reading by
    this much (rad; plus what `systems.input_monitor.ACCELERATION_BOUND` allows over the time
    since), in (0, 1]: a spike inside the joint's range is caught by it."""
    max_fallback_samples: int = 3
    """Consecutive failed solves (each applying the shifted plan) before the controller
    commands centre, in [0, 100]."""

    def __post_init__(self):
        _require(math.isfinite(self.max_age_periods) and 1 <= self.max_age_periods <= 100,
                 "FaultHandling.max_age_periods", "[1, 100] sensor periods",
                 self.max_age_periods)
        _require(math.isfinite(self.coast_s) and 0 <= self.coast_s <= 5,
                 "FaultHandling.coast_s", "[0, 5] s", self.coast_s)
        _require(math.isfinite(self.freeze_s) and 0 < self.freeze_s <= 5,
                 "FaultHandling.freeze_s", "(0, 5] s", self.freeze_s)
        _require(math.isfinite(self.jump_rad) and 0 < self.jump_rad <= 1,
                 "FaultHandling.jump_rad", "(0, 1] rad", self.jump_rad)
        _require(isinstance(self.max_fallback_samples, int)
                 and 0 <= self.max_fallback_samples <= 100,
                 "FaultHandling.max_fallback_samples", "an integer in [0, 100]",
                 self.max_fallback_samples)


def check_faults(faults: list) -> None:
    """Each entry's own checks (`__post_init__`: the YAML loader sets fields after
    construction; `scenario.validate_tree` does not walk lists)."""
    for fault in faults:
        fault.__post_init__()
