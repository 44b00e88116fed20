"""Scenarios as typed data: what to simulate, loaded from YAML with `yaml_load_typed`
(`dozer_drake.loading.load_scenario`).

This module is the schema and its checks only: unknown keys and wrong types are refused by the
loader; values out of range, and combinations of fields that contradict each other without any
physics entering (delays against the sensors, the sample time against the sensor period, a
terrain previewer without a terrain), are refused by each dataclass's `__post_init__` (run again
after loading, see `validate_tree`). Every error names the field. What a run derives from the
fields (its initial state by inverse kinematics, the controller's parameters with their model
error, the desired elevation, the ground) and the checks that need it are in
`dozer_drake.build.scenario_physics`.

No `from __future__ import annotations` here: pydrake's `yaml_load_typed` reads the dataclasses'
annotations as real types.
"""

import dataclasses
import math
from dataclasses import dataclass, field

from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import SimulatorConfig

from dozer_drake.fault_settings import Fault, FaultHandling, SolverFailure, check_faults
from dozer_drake.nmpc_settings import Acados, Casadi, Nmpc
from dozer_drake.parameters import (
    MachineParams,
    SensorParams,
    SoilParams,
    ValveDriverSettings,
    _require,
    check_knots,
)
from dozer_drake.sensing_settings import Sensing


@dataclass
class GroundProfile:
    """The original (uncut) ground along world x, which the terrain (body motion on the tracks,
    dozer_drake.model.ground) and the soil's cutting law (dozer_drake.model.cutting) share."""

    at_m: list[float] = field(default_factory=lambda: [0.0])
    """World x of the ground's knots (m), strictly increasing."""
    elevation_m: list[float] = field(default_factory=lambda: [0.0])
    """World elevation of the ground at each knot (m); linear between knots, the end values held
    beyond them. One knot is a level ground at that elevation."""
    grid_start_m: float = -5.0
    """World x where the terrain's ground grid starts (m)."""
    grid_end_m: float = 40.0
    """World x where it ends (m), at least 10 steps after grid_start_m."""
    grid_step_m: float = 0.02
    """Ground grid spacing (m), in [0.005, 0.5]."""

    def __post_init__(self):
        check_knots("GroundProfile", "at_m", self.at_m, elevation_m=self.elevation_m)
        _require(0.005 <= self.grid_step_m <= 0.5, "GroundProfile.grid_step_m",
                 "[0.005, 0.5] m", self.grid_step_m)
        _require(self.grid_end_m - self.grid_start_m >= 10 * self.grid_step_m,
                 "GroundProfile.grid_end_m", "a grid end at least 10 steps after grid_start_m",
                 self.grid_end_m)


@dataclass
class Terrain:
    """Terrain-coupled body motion (dozer_drake.model.ground, dozer_drake.systems.terrain): the
    ground is the scenario's `ground`, the tracks are `plant.undercarriage`."""

    enabled: bool = False
    """The body's z and pitch follow the ground under its tracks, cut by the blade as it goes
    (False: the knots of BodyMotion prescribe them)."""


@dataclass
class BodyMotion:
    """Prescribed motion of the vehicle body: knots of x, z and pitch over time, plus a constant
    forward speed added to x. A single knot is a stationary body."""

    times_s: list[float] = field(default_factory=lambda: [0.0])
    """Times of the knots (s): strictly increasing, >= 0; a smooth cubic through them, held
    beyond the last."""
    x_m: list[float] = field(default_factory=lambda: [0.0])
    """World x of the body frame at the knots (before adding speed_m_s * t)."""
    z_m: list[float] = field(default_factory=lambda: [0.0])
    """World z of the body frame at the knots (m)."""
    pitch_rad: list[float] = field(default_factory=lambda: [0.0])
    """Body pitch at the knots, nose up positive."""
    speed_m_s: float = 0.0
    """Constant forward speed, in [-5, 5] m/s (a dozer's top speed is about 3 m/s)."""
    terrain: Terrain = field(default_factory=Terrain)
    """With terrain.enabled, z and pitch come from the ground under the tracks instead of the
    knots; x is x_m[0] + speed_m_s t."""

    def __post_init__(self):
        check_knots("BodyMotion", "times_s", self.times_s, nonnegative=True, x_m=self.x_m,
                    z_m=self.z_m, pitch_rad=self.pitch_rad)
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
class SoilLoad(SoilParams):
    """The soil's cutting force on the edge (dozer_drake.systems.soil): the law's coefficients
    (parameters.SoilParams) and whether it acts. The original ground it cuts is the scenario's
    `ground`."""

    enabled: bool = False
    """Apply this law to the blade edge (False: the scenario's constant EdgeLoad)."""


@dataclass
class TestLaw:
    """The PD test law on joint 1 and its joint-angle reference knots (smooth cubic through
    them)."""

    __test__ = False  # not a pytest class

    times_s: list[float] = field(default_factory=lambda: [0.0])
    """Times of the reference knots (s): strictly increasing, >= 0."""
    theta1_rad: list[float] = field(default_factory=lambda: [0.0])
    """Joint 1 reference angle at each knot (rad)."""
    kp_per_rad: float = 15.0
    """Proportional gain: valve command per radian of joint error, >= 0."""
    kd_s_per_rad: float = 0.0
    """Derivative gain on the joint rate error, >= 0."""

    def __post_init__(self):
        check_knots("TestLaw", "times_s", self.times_s, nonnegative=True,
                    theta1_rad=self.theta1_rad)
        _require(self.kp_per_rad >= 0, "TestLaw.kp_per_rad", "a gain >= 0", self.kp_per_rad)
        _require(self.kd_s_per_rad >= 0, "TestLaw.kd_s_per_rad", "a gain >= 0",
                 self.kd_s_per_rad)


@dataclass
class Reference:
    """Desired world elevation of the blade's cutting edge (paper Sec. IV)."""

    domain: str = "time"
    """"time": elevation as a function of time (stationary vehicle); "space": as a function of
    the edge's world x. The previewer takes it at the edge's predicted world x over the
    horizon, which for constant speed is eq. (16)'s mapping dt = dx / v."""
    at: list[float] = field(default_factory=lambda: [0.0])
    """Knot abscissas: times (s) in the time domain, world x (m) in the space domain."""
    elevation_m: list[float] = field(default_factory=lambda: [0.03])
    """Desired world elevation of the edge at each knot (m); a shape-preserving cubic joins them
    and the end values hold beyond the knots."""

    def __post_init__(self):
        _require(self.domain in ("time", "space"), "Reference.domain", "'time' or 'space'",
                 self.domain)
        check_knots("Reference", "at", self.at, nonnegative=self.domain == "time",
                    elevation_m=self.elevation_m)


@dataclass
class FlowGainEstimator:
    """The valve's flow gain estimated against the NMPC's model and given to it
    (dozer_drake.systems.flow_gain_observer, dozer_drake.model.flow_gain): offset-free tracking
    under a flow mismatch, which the load observer (a torque) cannot see."""

    enabled: bool = False
    """Estimate k (the plant's valve flow over the model's) and scale the prediction model's
    (and the delay compensator's) rated flow by it. False: the model's valve as given (the
    paper)."""
    time_constant_s: float = 3.0
    """Forgetting time constant of the least squares (s), in [0.1, 1000]: long against the
    hydraulic transients (the compressibility's lag between flow and motion, tens of ms) and
    a lift's duration, so that one lift's data outweighs a reversal's; short enough to follow
    the oil's warming (minutes)."""
    prior_flow_m3_s: float = 1.0e-4
    """The prior k = 1 counts as one chamber's valve flow of this size (m^3/s) held for one
    time constant, > 0: 6 L/min, a tenth of a slow lift's, so the estimate keeps to 1 at rest
    and moves to the data's ratio within a lift."""
    limit_margin_pa: float = 0.5e6
    """A chamber enters the estimate only while its pressure is farther than this (Pa, >= 0)
    from the return (make-up) and relief pressures: near them a limit valve passes oil that
    the valve's flow does not (chamber A at the make-up valve while gravity lowers the blade
    took the estimate 12 % off on a model equal to the plant), and the pressure sensors'
    offset (0.1 MPa) decides which side of the corner the model sees. 0.5 MPa: the make-up
    valve's full flow is at 0.5 MPa below the return pressure."""
    gain_range: list[float] = field(default_factory=lambda: [0.5, 2.0])
    """[low, high] the estimate is clipped to, 0 < low <= 1 <= high: a valve off by more than
    a factor 2 is a fault, not a tolerance."""

    def __post_init__(self):
        _require(isinstance(self.enabled, bool), "FlowGainEstimator.enabled", "true or false",
                 self.enabled)
        _require(0.1 <= self.time_constant_s <= 1000, "FlowGainEstimator.time_constant_s",
                 "[0.1, 1000] s", self.time_constant_s)
        _require(self.prior_flow_m3_s > 0 and math.isfinite(self.prior_flow_m3_s),
                 "FlowGainEstimator.prior_flow_m3_s", "a flow > 0 (m^3/s)",
                 self.prior_flow_m3_s)
        _require(self.limit_margin_pa >= 0 and math.isfinite(self.limit_margin_pa),
                 "FlowGainEstimator.limit_margin_pa", "a pressure >= 0 (Pa)",
                 self.limit_margin_pa)
        _require(len(self.gain_range) == 2 and 0 < self.gain_range[0] <= 1 <= self.gain_range[1]
                 and math.isfinite(self.gain_range[1]), "FlowGainEstimator.gain_range",
                 "[low, high] with 0 < low <= 1 <= high", self.gain_range)


@dataclass
class Estimator:
    """The load observer for offset-free NMPC (dozer_drake.systems.load_observer), and the
    valve's flow gain (`FlowGainEstimator`)."""

    enabled: bool = False
    """Estimate the external joint torque and feed it to the NMPC's model (False: the paper,
    which gives the model tau_ext = 0)."""
    bandwidth_rad_s: float = 8.0
    """Observer bandwidth K (rad/s), in (0, 100]: the estimate follows a load step with time
    constant 1/K."""
    flow_gain: FlowGainEstimator = field(default_factory=FlowGainEstimator)
    """The valve's flow gain against the model (independent of `enabled`: a flow error, not a
    torque)."""

    def __post_init__(self):
        _require(0 < self.bandwidth_rad_s <= 100, "Estimator.bandwidth_rad_s", "(0, 100] rad/s",
                 self.bandwidth_rad_s)


@dataclass
class Delays:
    """Transport delays between the plant and the controller (the computation's own delay is
    not modelled here)."""

    measurement_s: float = 0.0
    """Transport delay of every sensor's sample on the bus (s), a multiple of
    sensors.sample_period_s in [0, 0.1] (a CAN bus: about 10 ms); needs sensors.enabled. A
    sample read by the NMPC at t_k is then sample_period_s + measurement_s old (the zero-order
    hold of the newest sample, taken one period before, plus the bus)."""
    valve_dead_time_s: float = 0.0
    """Dead time between the NMPC's command and the valve (s), in
    [0, nmpc.timing.sample_time_s): 10-30 ms for the pilot stage of an electro-hydraulic
    mobile valve."""
    compensate: bool = False
    """The NMPC predicts the measured state forward over the known delays (sample age plus
    measurement_s plus valve_dead_time_s) with its own model and the commands it sent
    (systems.delay_compensator), and plans from the state at which its command takes effect."""

    def __post_init__(self):
        _require(math.isfinite(self.measurement_s) and 0 <= self.measurement_s <= 0.1,
                 "Delays.measurement_s", "a delay in [0, 0.1] s", self.measurement_s)
        _require(math.isfinite(self.valve_dead_time_s) and 0 <= self.valve_dead_time_s <= 0.5,
                 "Delays.valve_dead_time_s", "a dead time in [0, nmpc.timing.sample_time_s)",
                 self.valve_dead_time_s)


def _default_simulator() -> SimulatorConfig:
    # RK3 with error control: an implicit scheme needs the Jacobian, which Drake can only take
    # by finite differences through these Python systems. The 10 ms step cap keeps the 100 Hz
    # logs. 3e-5 with the spool's rate scaled to order one (SpoolValve): the edge error is about
    # proportional to the setting (trench: 7e-7 m of a tight reference at 5e-5 in 4,336 steps,
    # 1.4e-6 m at 1e-4 in 3,772; the load scenario 1.03e-6 m at 5e-5), so 3e-5 keeps every
    # shipped scenario under 1e-6 m with a margin (main: 1e-4, the rate in 1/s, 6,866 steps).
    return SimulatorConfig(integration_scheme="runge_kutta3", accuracy=3e-5, max_step_size=0.01,
                           use_error_control=True)


@dataclass
class Scenario:
    """One simulation: the machine, its body motion, its load and its controller."""

    name: str = "unnamed"
    """The label in figure titles and metrics, and the default output folder out/<name>."""
    duration_s: float = 5.0
    """Simulated time (s), in (0, 600]."""
    initial_theta1_rad: float = 0.0
    """Joint 1 angle at t = 0; it must lie inside the stroke's joint range."""
    start_on_reference: bool = False
    """With the NMPC: start joint 1 where the blade edge is on its reference at t = 0, found by
    the inverse kinematics from initial_theta1_rad (which keeps its value; the angle used is
    `build.scenario_physics.initial_conditions(scenario).theta1_rad`, and it must lie inside
    the joint range)."""
    initial_pressure_a_pa: float = 1.0e6
    """Piston-side pressure at t = 0 (Pa); the rod side starts at the pressure that holds the
    blade still."""
    ground: GroundProfile = field(default_factory=GroundProfile)
    """The original (uncut) ground, shared by the terrain and the soil."""
    body_motion: BodyMotion = field(default_factory=BodyMotion)
    edge_load: EdgeLoad = field(default_factory=EdgeLoad)
    soil: SoilLoad = field(default_factory=SoilLoad)
    """Depth-dependent cutting force on the edge (dozer_drake.systems.soil); when enabled it
    replaces edge_load."""
    controller: str = "nmpc"
    """"nmpc" (the paper's NMPC with its previewer, the default) or "test_law" (the PD test
    law on joint 1, for exercising the plant without the NMPC). The sections of the other
    controller must stay at their defaults: a reference with the test law, or a test law with
    the NMPC, is refused rather than silently ignored."""
    test_law: TestLaw = field(default_factory=TestLaw)
    reference: Reference = field(default_factory=Reference)
    """The blade edge's world reference, tracked by the NMPC."""
    nmpc: Nmpc = field(default_factory=Nmpc)
    estimator: Estimator = field(default_factory=Estimator)
    plant: MachineParams = field(default_factory=MachineParams)
    """The plant's machine parameters (any field may be overridden in YAML; the arm's mass,
    centre of mass and inertia are built into the MultibodyPlant)."""
    model: MachineParams | None = None
    """The controller's own machine parameters (NMPC, previewer, load observer). None (the
    default): the same as `plant`, so changing the machine in one place changes both. Give it
    for a deliberate plant/model mismatch; read it through
    `build.scenario_physics.controller_params`."""
    model_error: dict[str, float] = field(default_factory=dict)
    """Deliberate relative model errors: dotted MachineParams path -> factor in (0, 10] on the
    model's value ({arm.mass_kg: 1.2} is a model 20 % heavier than the plant, its inertia
    scaled with it; arm.com_distance_m moves the centre of mass, the inertia following by the
    parallel-axis theorem; valve.deadband scales every opening table's overlap). Applied on top
    of `model` (or `plant`)."""
    sensors: SensorParams = field(default_factory=SensorParams)
    """The sensors the controller reads the plant through (off: the exact state)."""
    sensing: Sensing = field(default_factory=Sensing)
    """The machine-control kit's world-frame sensors (laser receiver, RTK GNSS) and the state
    estimator (dozer_drake.sensing_settings); the default adds nothing."""
    delays: Delays = field(default_factory=Delays)
    valve_driver: ValveDriverSettings = field(default_factory=ValveDriverSettings)
    """The machine's valve driver: its watchdog, start-up refusal and band
    (dozer_drake.systems.valve_driver)."""
    faults: list[Fault] = field(default_factory=list)
    """Faults injected into the run (dozer_drake.fault_settings): tagged entries, e.g.
    `- !SensorDropout {sensor: joint, start_s: 1.0, end_s: 1.5}`; none by default."""
    fault_handling: FaultHandling = field(default_factory=FaultHandling)
    """How the controller checks its inputs and handles failed solves
    (dozer_drake.systems.input_monitor)."""
    simulator: SimulatorConfig = field(default_factory=_default_simulator)
    log_period_s: float = 0.01
    """Sampling period of the logged signals (s), in (0, 1]."""

    def __post_init__(self):
        _require(math.isfinite(self.duration_s) and 0 < self.duration_s <= 600,
                 "Scenario.duration_s", "a duration in (0, 600] s", self.duration_s)
        _require(0 < self.log_period_s <= 1, "Scenario.log_period_s", "a period in (0, 1] s",
                 self.log_period_s)
        _require(self.controller in ("nmpc", "test_law"), "Scenario.controller",
                 "'nmpc' or 'test_law'", self.controller)
        self._check_unused_sections()
        check_faults(self.faults)
        if self.controller != "nmpc":
            _require(not any(isinstance(f, SolverFailure) for f in self.faults),
                     "Scenario.faults", "no SolverFailure unless controller is 'nmpc'",
                     self.faults)
        self._check_delays()
        self._check_sensing()
        if self.controller == "nmpc":
            _require(self.nmpc.previewer.kind != "terrain" or self.body_motion.terrain.enabled,
                     "PreviewerSettings.kind", "'paper' unless body_motion.terrain.enabled is "
                     "true", self.nmpc.previewer.kind)
            # The peers build their symbolic model once, from the model's constants.
            _require(not (self.estimator.flow_gain.enabled
                          and isinstance(self.nmpc.solver, (Casadi, Acados))),
                     "FlowGainEstimator.enabled", "false with the CasADi or acados peers "
                     "(their model is built once; snopt, ipopt or rti take the estimate)",
                     self.estimator.flow_gain.enabled)

    def starts_on_reference(self) -> bool:
        """Whether joint 1 starts where the edge is on its reference (NMPC only)."""
        return self.controller == "nmpc" and self.start_on_reference

    def _check_unused_sections(self) -> None:
        """A section the chosen controller does not read must be left at its defaults."""
        if self.controller == "test_law":
            unused = {"reference": Reference(), "nmpc": Nmpc(), "estimator": Estimator()}
            reason = ("its defaults: controller: test_law tracks test_law.theta1_rad and reads "
                      "no world reference, NMPC or estimator settings: set controller: nmpc, or "
                      "remove the section")
        else:
            unused = {"test_law": TestLaw()}
            reason = ("its defaults: controller: nmpc (the default) tracks the reference and "
                      "ignores test_law: set controller: test_law, or remove the section")
        for name, default in unused.items():
            _require(getattr(self, name) == default, f"Scenario.{name}", reason,
                     getattr(self, name))

    def measurement_delay_steps(self) -> int:
        """Delays.measurement_s in sensor sample periods."""
        return round(self.delays.measurement_s / self.sensors.sample_period_s)

    def measurement_age_s(self) -> float:
        """How old a sensed value is when the NMPC reads it at t_k: one sample period (the
        newest sample's hold) plus the bus delay; 0 without sensors."""
        if not self.sensors.enabled:
            return 0.0
        return (1 + self.measurement_delay_steps()) * self.sensors.sample_period_s

    def _check_sensing(self) -> None:
        """World sensors and the EKF read through the sensors, on their sample grid."""
        sensing, sensors = self.sensing, self.sensors
        if sensing.parts():
            _require(sensors.enabled, "Sensing.suite",
                     "'imu_only' unless sensors.enabled is true", sensing.suite)
        if sensing.estimator == "ekf":
            _require(sensors.enabled and self.controller == "nmpc", "Sensing.estimator",
                     "'complementary' unless sensors.enabled is true and controller is 'nmpc'",
                     sensing.estimator)
        for name in ("laser", "gnss"):
            part = getattr(sensing, name)
            if not any(p.startswith(name) for p in sensing.parts()):
                continue
            ratio = 1.0 / (part.rate_hz * sensors.sample_period_s)
            _require(abs(ratio - round(ratio)) < 1e-9,
                     f"{type(part).__name__}.rate_hz", "a rate whose period is a multiple of "
                     f"sensors.sample_period_s = {sensors.sample_period_s} s", part.rate_hz)

    def _check_delays(self) -> None:
        delays, sensors = self.delays, self.sensors
        if delays.measurement_s > 0:
            _require(sensors.enabled, "Delays.measurement_s",
                     "0 unless sensors.enabled (the delay is the sensors' bus)",
                     delays.measurement_s)
            steps = delays.measurement_s / sensors.sample_period_s
            _require(abs(steps - round(steps)) < 1e-9, "Delays.measurement_s",
                     f"a multiple of sensors.sample_period_s = {sensors.sample_period_s} s",
                     delays.measurement_s)
        if delays.valve_dead_time_s > 0 or delays.compensate:
            _require(self.controller == "nmpc", "Scenario.controller",
                     "'nmpc' when delays.valve_dead_time_s > 0 or delays.compensate",
                     self.controller)
        ts = self.nmpc.timing.sample_time_s
        _require(delays.valve_dead_time_s < ts, "Delays.valve_dead_time_s",
                 f"a dead time in [0, nmpc.timing.sample_time_s = {ts}) s",
                 delays.valve_dead_time_s)
        if sensors.enabled and self.controller == "nmpc":
            ratio = ts / sensors.sample_period_s
            _require(abs(ratio - round(ratio)) < 1e-9, "SensorParams.sample_period_s",
                     f"a period that divides nmpc.timing.sample_time_s = {ts} s",
                     sensors.sample_period_s)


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


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as YAML, every field written out (for the run's output folder)."""
    return yaml_dump_typed(scenario)
