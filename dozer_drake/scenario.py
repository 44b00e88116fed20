"""Scenarios as typed data: what to simulate, loaded from YAML with `yaml_load_typed`.

Unknown keys and wrong types are refused by the loader; values out of range are refused by each
dataclass's `__post_init__` (run again after loading, see `validate_tree`), before anything is
simulated. Every error names the field.
"""

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.systems.analysis import SimulatorConfig

from dozer_drake.parameters import MachineParams, _require


def _check_knots(owner: str, times: list[float], **series: list[float]) -> None:
    t = np.asarray(times, dtype=float)
    _require(t.ndim == 1 and t.size >= 1 and bool(np.all(np.isfinite(t))), f"{owner}.times_s",
             "a list of at least one finite time", times)
    _require(bool(np.all(np.diff(t) > 0)), f"{owner}.times_s", "strictly increasing times",
             times)
    _require(t[0] >= 0, f"{owner}.times_s", "times >= 0", times)
    for name, values in series.items():
        _require(len(values) == t.size and all(math.isfinite(v) for v in values),
                 f"{owner}.{name}", f"{t.size} finite values (one per entry of times_s)", values)


@dataclass
class BodyMotion:
    """Prescribed motion of the vehicle body: knots of x, z and pitch over time, plus a constant
    forward speed added to x. A single knot is a stationary body."""

    times_s: list[float] = field(default_factory=lambda: [0.0])
    x_m: list[float] = field(default_factory=lambda: [0.0])
    """World x of the body frame at the knots (before adding speed_m_s * t)."""
    z_m: list[float] = field(default_factory=lambda: [0.0])
    pitch_rad: list[float] = field(default_factory=lambda: [0.0])
    """Body pitch at the knots, nose up positive."""
    speed_m_s: float = 0.0
    """Constant forward speed, in [-5, 5] m/s (a dozer's top speed is about 3 m/s)."""

    def __post_init__(self):
        _check_knots("BodyMotion", self.times_s, x_m=self.x_m, z_m=self.z_m,
                     pitch_rad=self.pitch_rad)
        _require(all(abs(p) < 0.6 for p in self.pitch_rad), "BodyMotion.pitch_rad",
                 "pitch angles within (-0.6, 0.6) rad", self.pitch_rad)
        _require(math.isfinite(self.speed_m_s) and abs(self.speed_m_s) <= 5.0,
                 "BodyMotion.speed_m_s", "a speed in [-5, 5] m/s", self.speed_m_s)


@dataclass
class EdgeLoad:
    """A world-frame downward force on the blade's cutting edge (the paper's 20 kN test)."""

    downward_force_n: float = 0.0
    """Force pulling the edge down (N), in [-2e5, 2e5]; negative pushes it up."""
    start_s: float = 0.0
    """When the force starts (s, >= 0)."""
    ramp_s: float = 0.0
    """How long it takes to rise from zero to its full value (s, >= 0; 0 is a step)."""

    def __post_init__(self):
        _require(math.isfinite(self.downward_force_n) and abs(self.downward_force_n) <= 2e5,
                 "EdgeLoad.downward_force_n", "a force in [-2e5, 2e5] N", self.downward_force_n)
        _require(math.isfinite(self.start_s) and self.start_s >= 0, "EdgeLoad.start_s",
                 "a time >= 0", self.start_s)
        _require(math.isfinite(self.ramp_s) and self.ramp_s >= 0, "EdgeLoad.ramp_s",
                 "a duration >= 0", self.ramp_s)


@dataclass
class TestLaw:
    """The PD test law on joint 1 and its joint-angle reference knots (smooth cubic through
    them)."""

    __test__ = False  # not a pytest class

    times_s: list[float] = field(default_factory=lambda: [0.0])
    theta1_rad: list[float] = field(default_factory=lambda: [0.0])
    kp_per_rad: float = 15.0
    """Proportional gain: valve command per radian of joint error, >= 0."""
    kd_s_per_rad: float = 0.0
    """Derivative gain on the joint rate error, >= 0."""

    def __post_init__(self):
        _check_knots("TestLaw", self.times_s, theta1_rad=self.theta1_rad)
        _require(self.kp_per_rad >= 0, "TestLaw.kp_per_rad", "a gain >= 0", self.kp_per_rad)
        _require(self.kd_s_per_rad >= 0, "TestLaw.kd_s_per_rad", "a gain >= 0",
                 self.kd_s_per_rad)


def _default_simulator() -> SimulatorConfig:
    # RK3 with error control: implicit schemes are 5-20x slower here because their Jacobians
    # are finite differences through Python systems. The 10 ms step cap keeps the 100 Hz logs.
    return SimulatorConfig(integration_scheme="runge_kutta3", accuracy=1e-4, max_step_size=0.01,
                           use_error_control=True)


@dataclass
class Scenario:
    """One simulation: the machine, its body motion, its load and its controller."""

    name: str = "unnamed"
    duration_s: float = 5.0
    """Simulated time (s), in (0, 600]."""
    initial_theta1_rad: float = 0.0
    """Joint 1 angle at t = 0; it must lie inside the stroke's joint range."""
    initial_pressure_a_pa: float = 1.0e6
    """Piston-side pressure at t = 0 (Pa); the rod side starts at the pressure that holds the
    blade still."""
    body_motion: BodyMotion = field(default_factory=BodyMotion)
    edge_load: EdgeLoad = field(default_factory=EdgeLoad)
    test_law: TestLaw = field(default_factory=TestLaw)
    plant: MachineParams = field(default_factory=MachineParams)
    """The plant's machine parameters (any field may be overridden in YAML)."""
    simulator: SimulatorConfig = field(default_factory=_default_simulator)
    log_period_s: float = 0.01
    """Sampling period of the logged signals (s), in (0, 1]."""

    def __post_init__(self):
        _require(math.isfinite(self.duration_s) and 0 < self.duration_s <= 600,
                 "Scenario.duration_s", "a duration in (0, 600] s", self.duration_s)
        _require(0 < self.log_period_s <= 1, "Scenario.log_period_s", "a period in (0, 1] s",
                 self.log_period_s)
        from dozer_drake.physics import joint_range

        lo, hi = joint_range(self.plant.arm, self.plant.cylinder)
        _require(lo < self.initial_theta1_rad < hi, "Scenario.initial_theta1_rad",
                 f"an angle inside the stroke's joint range ({lo:.4f}, {hi:.4f}) rad",
                 self.initial_theta1_rad)
        cyl = self.plant.cylinder
        _require(cyl.return_pressure_pa <= self.initial_pressure_a_pa < cyl.supply_pressure_pa,
                 "Scenario.initial_pressure_a_pa",
                 f"a pressure in [{cyl.return_pressure_pa}, {cyl.supply_pressure_pa}) Pa",
                 self.initial_pressure_a_pa)


def validate_tree(obj):
    """Runs `__post_init__` bottom-up on a loaded dataclass tree (the YAML loader sets fields
    after construction, so the constructor's checks must run again)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            validate_tree(value)
    if hasattr(obj, "__post_init__"):
        obj.__post_init__()
    return obj


def load_scenario(filename: str | None = None, data: str | None = None) -> Scenario:
    """Loads and validates a scenario from a YAML file or string."""
    scenario = yaml_load_typed(schema=Scenario, filename=filename, data=data)
    return validate_tree(scenario)


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as YAML, every field written out (for the run's output folder)."""
    return yaml_dump_typed(scenario)
