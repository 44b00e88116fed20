"""Scenarios as typed data: what to simulate, loaded from YAML with `yaml_load_typed`.

Unknown keys and wrong types are refused by the loader; values out of range are refused by each
dataclass's `__post_init__` (run again after loading, see `validate_tree`), before anything is
simulated. Every error names the field. Validation changes no field: what a run derives from
the fields (its initial state) is computed by `Scenario.initial_conditions`, for the checks and
for the diagram alike.

No `from __future__ import annotations` here: pydrake's `yaml_load_typed` reads the dataclasses'
annotations as real types.
"""

import copy
import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.systems.analysis import SimulatorConfig

from dozer_drake.control.backends import SOLVERS as SOLVER_NAMES
from dozer_drake.model.ground import GroundGrid, grid_ground, track_pose
from dozer_drake.model.kinematics import edge_in_world, joint_angle_for_edge_elevation
from dozer_drake.model.motion import PrescribedBodyPath, body_pose_trajectory
from dozer_drake.model.physics import holding_pressures, joint_range
from dozer_drake.overrides import check_keys, overrides_yaml
from dozer_drake.overrides import field_type
from dozer_drake.parameters import MachineParams, SensorParams, _require, check_knots
from dozer_drake.reference import DesiredElevation


@dataclass
class Terrain:
    """The ground and the tracks riding on it (dozer_drake.model.ground,
    dozer_drake.systems.terrain)."""

    enabled: bool = False
    """The body's z and pitch follow the ground under its tracks, cut by the blade as it goes
    (False: the knots of BodyMotion prescribe them)."""
    ground_at_m: list[float] = field(default_factory=lambda: [0.0])
    """World x of the original (uncut) ground's knots (m); linear between, held beyond."""
    ground_elevation_m: list[float] = field(default_factory=lambda: [0.0])
    track_length_m: float = 3.0
    """Track contact length (m), in [1, 6]: 2.6-3.2 m on a 20 t dozer; the body frame's origin
    is at its middle."""
    grid_start_m: float = -5.0
    """World x where the ground grid starts (m)."""
    grid_end_m: float = 40.0
    grid_step_m: float = 0.02
    """Ground grid spacing (m), in [0.005, 0.5]."""
    undercarriage_frequency_hz: float = 3.0
    """Natural frequency of the body's elevation and pitch on its undercarriage and the soil,
    in [0.5, 20] Hz: a crawler's pitch mode on firm soil is at 2-4 Hz."""
    undercarriage_damping: float = 1.0
    """Damping ratio of that mode, in [0.1, 3] (tracks on soil are heavily damped)."""

    def __post_init__(self):
        check_knots("Terrain", "ground_at_m", self.ground_at_m,
                    ground_elevation_m=self.ground_elevation_m)
        _require(1.0 <= self.track_length_m <= 6.0, "Terrain.track_length_m", "[1, 6] m",
                 self.track_length_m)
        _require(0.005 <= self.grid_step_m <= 0.5, "Terrain.grid_step_m", "[0.005, 0.5] m",
                 self.grid_step_m)
        _require(self.grid_end_m - self.grid_start_m >= 10 * self.grid_step_m,
                 "Terrain.grid_end_m", "a grid end at least 10 steps after grid_start_m",
                 self.grid_end_m)
        _require(0.5 <= self.undercarriage_frequency_hz <= 20,
                 "Terrain.undercarriage_frequency_hz", "[0.5, 20] Hz",
                 self.undercarriage_frequency_hz)
        _require(0.1 <= self.undercarriage_damping <= 3, "Terrain.undercarriage_damping",
                 "[0.1, 3]", self.undercarriage_damping)

    def original_ground(self) -> tuple[GroundGrid, np.ndarray]:
        """The ground grid and the original (uncut) ground's heights on it (m)."""
        grid = GroundGrid.spanning(self.grid_start_m, self.grid_end_m, self.grid_step_m)
        return grid, np.interp(grid.x, self.ground_at_m, self.ground_elevation_m)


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

    def path(self) -> PrescribedBodyPath:
        """The knots' pose over time (the knot spline plus speed_m_s t on x)."""
        return PrescribedBodyPath(body_pose_trajectory(self.times_s, self.x_m, self.z_m,
                                                       self.pitch_rad), self.speed_m_s)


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
class SoilParams:
    """The cutting-force law of dozer_drake.model.cutting and the original ground it cuts.

    The coefficients are linear in depth, per metre of depth across the whole blade width. The
    law is deliberately simple (no soil pile, no blade angle, no memory of what was cut): it is
    a load that appears when the edge enters the ground and grows as it goes deeper, for testing
    the controller and the load observer against a state-dependent disturbance.
    """

    enabled: bool = False
    """Apply this law to the blade edge (False: the scenario's constant EdgeLoad)."""
    vertical_n_per_m: float = 1.0e5
    """k_vertical (N/m, >= 0): the edge is pulled down by k_vertical * depth. 1e5 N/m gives the
    paper's 20 kN test load (Fig. 8) at 0.2 m depth, about the depth of the trench of its
    scenario 2."""
    horizontal_n_per_m: float = 4.0e5
    """k_horizontal (N/m, >= 0): forward travel is resisted by k_horizontal * depth. 4e5 N/m
    gives 80 kN at 0.2 m depth. A 20 t class dozer's maximum drawbar pull is about its weight
    times a traction coefficient near 0.9 (about 180 kN on firm ground); in a moderate cut with
    a moderate soil pile, roughly half of it goes to cutting at the edge and the rest to pushing
    the pile ahead of the blade. 80 kN at 0.2 m is that half."""
    ground_at_m: list[float] = field(default_factory=lambda: [0.0])
    """World x of the original ground's knots (m), strictly increasing."""
    ground_elevation_m: list[float] = field(default_factory=lambda: [0.0])
    """World elevation of the original ground at each knot (m); linear between knots, the end
    values held beyond them. One knot is a level ground at that elevation."""

    def __post_init__(self):
        for name in ("vertical_n_per_m", "horizontal_n_per_m"):
            value = getattr(self, name)
            _require(isinstance(value, (int, float)) and not isinstance(value, bool)
                     and math.isfinite(value) and value >= 0, f"SoilParams.{name}",
                     "a finite coefficient >= 0 (N/m)", value)
        check_knots("SoilParams", "ground_at_m", self.ground_at_m,
                    ground_elevation_m=self.ground_elevation_m)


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

    def desired_elevation(self) -> DesiredElevation:
        """The desired elevation as a function of t or of the edge's world x."""
        return DesiredElevation(self.domain, self.at, self.elevation_m)


@dataclass
class Nmpc:
    """The NMPC of paper Sec. III and its previewer (Sec. IV). The horizons, weights and
    sample time default to the paper's; the fields on how the solves run (tolerance, limits,
    warm start, preconditioner refresh, joint-range constraint) are this implementation's."""

    solver: str = "snopt"
    """"snopt" or "ipopt" (through Drake's MathematicalProgram), "rti" (the real-time
    iteration: one Gauss-Newton QP per sample, control.rti_backend), or one of the
    benchmark's peers on the same OCP: "casadi-ipopt", "casadi-ipopt-mx", "casadi-sqp-gn",
    "casadi-sqp-gn-jit" (the `casadi` extra), "acados-rti", "acados-sqp" (the `acados`
    extra); see control.backends."""
    sample_time_s: float = 0.04
    """Ts, in [0.005, 0.5] s."""
    prediction_horizon: int = 10
    """Np, in [2, 100]."""
    control_horizon: int = 5
    """Nc, in [1, Np]."""
    q_weight: float = 10.0
    """Q of eq. (15) (1/rad^2)."""
    q_growth: float = 2.0
    """Q(k) = Q q_growth^(k-1) (the paper's 2^(k-1))."""
    r_weight: float = 2.0e-4
    """R of eq. (15), on input increments."""
    w_weight: float = 50.0
    """Terminal weight W of eq. (15) (1/rad^2)."""
    substeps: int = 6
    """RK4 substeps of the prediction model per Ts, in [3, 100]: with fewer, RK4 is unstable on
    the default machine's friction mode (about 150 1/s at rest), and 4 resolve its 15 Hz
    hydraulic mode so poorly that loaded solves stall."""
    friction_smoothing_m_s: float = 0.005
    """Width of the tanh replacing sign() in the model's friction (m/s), in [0.002, 0.1]:
    narrower makes the friction mode too stiff for RK4 at rest."""
    opening_smoothing: float = 0.01
    """Spool travel over which the model's opening tables are rounded (> 0)."""
    limit_valve_smoothing_pa: float = 0.2e6
    """Pressure over which the model's make-up and relief valves' corners are rounded (Pa,
    > 0); the model's limit valves are exactly closed farther than half of it from their
    cracking pressures."""
    cost_scale: float = 1.0e3
    """Constant factor on the cost (same minimiser; values near one for the tolerances)."""
    max_iterations: int = 100
    """Solver iteration limit per program solved (SNOPT major iterations, IPOPT iterations):
    a solve whose box-only plan leaves the joint range solves the constrained program after
    it, with a limit of its own (see joint_range_constraint)."""
    warm_start_gauss_newton_steps: int = 1
    """Gauss-Newton steps that refine the shifted previous plan before the solver starts from
    it (box-only program; for every solver, the CasADi peer too), in [0, 20] (0: the shifted
    plan as is). It changes where the solver starts, not what it solves: a start closer to the
    minimum shortens the slowest solves."""
    preconditioner_refresh_iterations: int = 15
    """SNOPT without the joint-range constraint only (see joint_range_constraint): a solve not
    converged after this many major iterations restarts from its iterate with the Gauss-Newton
    preconditioner recomputed there, within max_iterations in total (0: never). It shortens
    the longest solves (near velocity reversals, where the preconditioner of the starting
    point no longer fits the iterate); on a non-convex problem, though, any change of the
    solver's path may end in another local minimum."""
    optimality_tolerance: float = 1.0e-5
    """SNOPT major optimality tolerance / IPOPT tol, on the cost scaled by cost_scale: a
    tighter one costs rollouts per solve without changing the closed loop's tracking."""
    joint_range_constraint: str = "when_needed"
    """"when_needed": solve without the joint-range constraint first and again with it only
    if that plan leaves the joint range (the same solution whenever the constraint is
    inactive, at less cost); "always": every solve has it."""
    use_body_pitch: bool = False
    """Give the prediction model the measured body pitch in its gravity term (False: the paper's
    level-body eq. 1)."""
    model_backend: str = "numba"
    """How the prediction model runs: "numba" (compiled) or "numpy" (the reference). Both
    evaluate the same functions."""
    previewer: str = "paper"
    """"paper": body poses over the horizon by eq. (17)'s constant rates; "terrain": predicted
    from the ground already cut under the tracks' path (needs body_motion.terrain.enabled)."""
    ik_iterations: int = 0
    """Refinements of the edge's world x in the space-domain preview (0: the paper's blade pose
    held from the start of the horizon)."""
    deadline_ms: float = 0.0
    """No solve returns later than this after it starts (ms): one stopped there applies its
    best feasible plan so far, else the shifted plan, and is counted (SolveRecord.
    deadline_stop). 0: half the sample time (the default: half a sample is left for the
    command to act before the next solve); inf: no deadline. Else in (0, 1000 Ts]."""
    command_timing: str = "start"
    """When a solve's command reaches the valve: "start" at the instant its solve started (as
    if computing took no time; the paper's and today's default); "measured" at t_k plus the
    solve's measured wall time, rounded up to the release grid (command_release_period_ms);
    "next_sample" at t_{k+1} (a one-sample delay)."""
    command_release_period_ms: float = 1.0
    """"measured" only: the period of the update that releases a computed command once its
    time has come (ms), in [0.1, 1000 Ts / 2]: the applied delay is the wall time rounded up
    to this grid (offset by half a period from the samples). Finer costs events."""
    delay_compensation: bool = True
    """With a delayed command (command_timing "measured" or "next_sample"): predict the
    state at the instant the command will act, with the command held until then, and solve
    from there against the reference shifted as far (the expected delay: Ts for next_sample,
    the previous solve's applied delay for measured). False: solve from the measured state."""
    rti_iterations: int = 1
    """solver "rti": Gauss-Newton QPs per sample, in [1, 10] (in the preparation phase with
    rti_preparation, on the predicted next state; else at the measured state): the first
    always; each further one (re-linearised at the last iterate) only if the time left before
    the deadline exceeds twice the longest iteration so far."""
    rti_preparation: bool = True
    """solver "rti": split each sample into a preparation phase, run once the command is out
    (the Gauss-Newton iterations on the predicted next state, linearised in it too), and a
    feedback phase on the measurement that corrects that linearisation to first order and
    solves one QP, with no rollout (control.rti_backend). False: every iteration at the
    measured state, all of it before the command. Solver "acados-rti": acados's own
    preparation and feedback phases (control.acados_backend)."""
    rti_line_search: bool = True
    """solver "rti": accept a QP step only if the true cost falls (and the true joint range
    holds), halving it up to 3 times (one rollout each; none: the plan stays). False: the
    full step, the classic real-time iteration, which oscillates near the trench's velocity
    reversals (max error 6.8 mm against SNOPT's 1.47 mm; 2.1 mm with the line search)."""
    rti_step_tolerance: float = 1.0e-3
    """solver "rti": no further iteration after a step that moved no input by this much (> 0):
    the valve's command resolution is far coarser."""
    qp_solver: str = "osqp"
    """solver "rti": the QP solver Drake ships that solves the real-time iteration's QP:
    "osqp" or "clarabel"."""

    @property
    def deadline_s(self) -> float:
        """The effective deadline (s): deadline_ms, or Ts / 2 for 0; inf for none."""
        return 0.5 * self.sample_time_s if self.deadline_ms == 0 else 1e-3 * self.deadline_ms

    def __post_init__(self):
        _require(self.solver in SOLVER_NAMES, "Nmpc.solver",
                 ", ".join(repr(name) for name in SOLVER_NAMES), self.solver)
        _require(0.005 <= self.sample_time_s <= 0.5, "Nmpc.sample_time_s", "[0.005, 0.5] s",
                 self.sample_time_s)
        _require(isinstance(self.prediction_horizon, int) and 2 <= self.prediction_horizon <= 100,
                 "Nmpc.prediction_horizon", "an integer in [2, 100]", self.prediction_horizon)
        _require(isinstance(self.control_horizon, int)
                 and 1 <= self.control_horizon <= self.prediction_horizon,
                 "Nmpc.control_horizon", f"an integer in [1, {self.prediction_horizon}]",
                 self.control_horizon)
        for name in ("q_weight", "r_weight", "w_weight"):
            _require(getattr(self, name) >= 0, f"Nmpc.{name}", "a weight >= 0",
                     getattr(self, name))
        _require(0.002 <= self.friction_smoothing_m_s <= 0.1, "Nmpc.friction_smoothing_m_s",
                 "[0.002, 0.1] m/s", self.friction_smoothing_m_s)
        for name in ("q_growth", "opening_smoothing", "limit_valve_smoothing_pa", "cost_scale",
                     "optimality_tolerance"):
            _require(getattr(self, name) > 0, f"Nmpc.{name}", "a value > 0", getattr(self, name))
        _require(isinstance(self.substeps, int) and 3 <= self.substeps <= 100, "Nmpc.substeps",
                 "an integer in [3, 100]", self.substeps)
        _require(isinstance(self.max_iterations, int) and self.max_iterations >= 1,
                 "Nmpc.max_iterations", "an integer >= 1", self.max_iterations)
        _require(isinstance(self.warm_start_gauss_newton_steps, int)
                 and 0 <= self.warm_start_gauss_newton_steps <= 20,
                 "Nmpc.warm_start_gauss_newton_steps", "an integer in [0, 20]",
                 self.warm_start_gauss_newton_steps)
        _require(isinstance(self.preconditioner_refresh_iterations, int)
                 and self.preconditioner_refresh_iterations >= 0,
                 "Nmpc.preconditioner_refresh_iterations", "an integer >= 0 (0: never)",
                 self.preconditioner_refresh_iterations)
        _require(self.joint_range_constraint in ("when_needed", "always"),
                 "Nmpc.joint_range_constraint", "'when_needed' or 'always'",
                 self.joint_range_constraint)
        _require(self.previewer in ("paper", "terrain"), "Nmpc.previewer",
                 "'paper' or 'terrain'", self.previewer)
        _require(self.model_backend in ("numba", "numpy"), "Nmpc.model_backend",
                 "'numba' or 'numpy'", self.model_backend)
        _require(isinstance(self.ik_iterations, int) and 0 <= self.ik_iterations <= 10,
                 "Nmpc.ik_iterations", "an integer in [0, 10]", self.ik_iterations)
        ts_ms = 1e3 * self.sample_time_s
        _require(self.deadline_ms == 0 or self.deadline_ms == math.inf
                 or 0 < self.deadline_ms <= ts_ms, "Nmpc.deadline_ms",
                 f"0 (Ts / 2), inf (none) or a value in (0, {ts_ms:g}] ms", self.deadline_ms)
        _require(self.command_timing in ("start", "measured", "next_sample"),
                 "Nmpc.command_timing", "'start', 'measured' or 'next_sample'",
                 self.command_timing)
        _require(0.1 <= self.command_release_period_ms <= ts_ms / 2,
                 "Nmpc.command_release_period_ms", f"[0.1, {ts_ms / 2:g}] ms",
                 self.command_release_period_ms)
        samples_per_release = ts_ms / self.command_release_period_ms
        _require(abs(samples_per_release - round(samples_per_release)) < 1e-6,
                 "Nmpc.command_release_period_ms", f"a divisor of Ts = {ts_ms:g} ms (the "
                 "release grid must not meet the samples)", self.command_release_period_ms)
        _require(isinstance(self.rti_iterations, int) and 1 <= self.rti_iterations <= 10,
                 "Nmpc.rti_iterations", "an integer in [1, 10]", self.rti_iterations)
        _require(self.rti_step_tolerance > 0, "Nmpc.rti_step_tolerance", "a value > 0",
                 self.rti_step_tolerance)
        _require(self.qp_solver in ("osqp", "clarabel"), "Nmpc.qp_solver",
                 "'osqp' or 'clarabel'", self.qp_solver)


@dataclass
class Estimator:
    """The load observer for offset-free NMPC (dozer_drake.systems.load_observer)."""

    enabled: bool = False
    """Estimate the external joint torque and feed it to the NMPC's model (False: the paper,
    which gives the model tau_ext = 0)."""
    bandwidth_rad_s: float = 8.0
    """Observer bandwidth K (rad/s), in (0, 100]: the estimate follows a load step with time
    constant 1/K."""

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
    """Dead time between the NMPC's command and the valve (s), in [0, nmpc.sample_time_s):
    10-30 ms for the pilot stage of an electro-hydraulic mobile valve."""
    compensate: bool = False
    """The NMPC predicts the measured state forward over the known delays (sample age plus
    measurement_s plus valve_dead_time_s) with its own model and the commands it sent
    (systems.delay_compensator), and plans from the state at which its command takes effect."""

    def __post_init__(self):
        _require(math.isfinite(self.measurement_s) and 0 <= self.measurement_s <= 0.1,
                 "Delays.measurement_s", "a delay in [0, 0.1] s", self.measurement_s)
        _require(math.isfinite(self.valve_dead_time_s) and 0 <= self.valve_dead_time_s <= 0.5,
                 "Delays.valve_dead_time_s", "a dead time in [0, nmpc.sample_time_s)",
                 self.valve_dead_time_s)


def apply_model_error(params: MachineParams, factors: dict[str, float]) -> MachineParams:
    """A copy of `params` with each numeric field at a dotted path ("arm.mass_kg") multiplied
    by its factor. "valve.deadband" scales the overlap (leading closed travel) of every
    opening table. An unknown path or a factor outside (0, 10] raises naming it."""
    for path, factor in factors.items():
        _require(isinstance(factor, (int, float)) and math.isfinite(factor)
                 and 0 < factor <= 10, f"Scenario.model_error[{path!r}]",
                 "a relative factor in (0, 10]", factor)
        if path == "valve.deadband":
            params = _scaled_deadband(params, factor)
            continue
        try:
            kind = field_type(MachineParams, path)
        except ValueError as error:
            raise ValueError(f"Scenario.model_error: {error}") from error
        _require(kind is float, f"Scenario.model_error[{path!r}]",
                 "the path of a numeric (float) field of MachineParams, or valve.deadband", kind)
        if path in ("arm.mass_kg", "arm.com_distance_m"):
            params = dataclasses.replace(params, arm=_scaled_arm(params.arm, path[4:], factor))
        else:
            params = _replaced(params, path.split("."), factor)
    return validate_tree(params)


def _scaled_arm(arm, name: str, factor: float):
    """The arm with its mass or centre-of-mass distance scaled, the inertia about the joint
    following by the parallel-axis theorem (the inertia about the centre of mass scales with
    the mass: the same shape, denser)."""
    m, d = arm.mass_kg, arm.com_distance_m
    own = arm.inertia_about_joint_kg_m2 - m * d**2
    if name == "mass_kg":
        m, own = m * factor, own * factor
    else:
        d = d * factor
    return dataclasses.replace(arm, mass_kg=m, com_distance_m=d,
                               inertia_about_joint_kg_m2=own + m * d**2)


def _replaced(obj, keys: list[str], factor: float):
    value = getattr(obj, keys[0])
    new = value * factor if len(keys) == 1 else _replaced(value, keys[1:], factor)
    return dataclasses.replace(obj, **{keys[0]: new})


def _scaled_deadband(params: MachineParams, factor: float) -> MachineParams:
    valve = params.valve
    tables = {}
    for name in ("table_pa", "table_pb", "table_at", "table_bt"):
        table = getattr(valve, name)
        band = table.deadband()
        tables[name] = dataclasses.replace(table, spool_position=[
            x * factor if x <= band else x for x in table.spool_position])
    return dataclasses.replace(params, valve=dataclasses.replace(valve, **tables))


def _default_simulator() -> SimulatorConfig:
    # RK3 with error control: an implicit scheme needs the Jacobian, which Drake can only take
    # by finite differences through these Python systems. The 10 ms step cap keeps the 100 Hz
    # logs.
    return SimulatorConfig(integration_scheme="runge_kutta3", accuracy=1e-4, max_step_size=0.01,
                           use_error_control=True)


@dataclass(frozen=True)
class InitialConditions:
    """What a scenario's run starts from at t = 0, derived from its fields by
    `Scenario.initial_conditions`: validation checks it, the diagram is initialised from it."""

    body_pose: np.ndarray
    """[x (m), z (m), pitch (rad)] of the body frame in the world."""
    body_velocity: np.ndarray
    """[x_dot (m/s), z_dot (m/s), pitch_dot (rad/s)]."""
    theta1_rad: float
    """Joint 1's angle (at rest)."""
    edge_position: np.ndarray
    """[x, z] of the blade edge in the world (m)."""


@dataclass
class Scenario:
    """One simulation: the machine, its body motion, its load and its controller."""

    name: str = "unnamed"
    duration_s: float = 5.0
    """Simulated time (s), in (0, 600]."""
    initial_theta1_rad: float = 0.0
    """Joint 1 angle at t = 0; it must lie inside the stroke's joint range."""
    start_on_reference: bool = False
    """With the NMPC: start joint 1 where the blade edge is on its reference at t = 0, found by
    the inverse kinematics from initial_theta1_rad (which keeps its value; the angle used is
    `initial_conditions().theta1_rad`, and it must lie inside the joint range)."""
    initial_pressure_a_pa: float = 1.0e6
    """Piston-side pressure at t = 0 (Pa); the rod side starts at the pressure that holds the
    blade still."""
    body_motion: BodyMotion = field(default_factory=BodyMotion)
    edge_load: EdgeLoad = field(default_factory=EdgeLoad)
    soil: SoilParams = field(default_factory=SoilParams)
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
    for a deliberate plant/model mismatch; read it through `model_params()`."""
    model_error: dict[str, float] = field(default_factory=dict)
    """Deliberate relative model errors: dotted MachineParams path -> factor in (0, 10] on the
    model's value ({arm.mass_kg: 1.2} is a model 20 % heavier than the plant, its inertia
    scaled with it; arm.com_distance_m moves the centre of mass, the inertia following by the
    parallel-axis theorem; valve.deadband scales every opening table's overlap). Applied on top of `model` (or `plant`)."""
    sensors: SensorParams = field(default_factory=SensorParams)
    """The sensors the controller reads the plant through (off: the exact state)."""
    delays: Delays = field(default_factory=Delays)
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
        lo, hi = joint_range(self.plant.arm, self.plant.cylinder)
        self.model_params()  # raises on a bad model_error
        self._check_delays()
        if self.controller == "nmpc":
            _require(self.nmpc.previewer != "terrain" or self.body_motion.terrain.enabled,
                     "Nmpc.previewer", "'paper' unless body_motion.terrain.enabled is true",
                     self.nmpc.previewer)
            self._check_reach(lo, hi)
        initial = self.initial_conditions()
        angle = ("Scenario.start_on_reference (the angle on the reference)"
                 if self._starts_on_reference() else "Scenario.initial_theta1_rad")
        _require(lo < initial.theta1_rad < hi, angle,
                 f"an angle inside the stroke's joint range ({lo:.4f}, {hi:.4f}) rad",
                 initial.theta1_rad)
        cyl = self.plant.cylinder
        _require(cyl.return_pressure_pa <= self.initial_pressure_a_pa < cyl.supply_pressure_pa,
                 "Scenario.initial_pressure_a_pa",
                 f"a pressure in [{cyl.return_pressure_pa}, {cyl.supply_pressure_pa}) Pa",
                 self.initial_pressure_a_pa)
        _, p_b = holding_pressures(self.plant.arm, cyl, initial.theta1_rad,
                                   self.initial_pressure_a_pa, initial.body_pose[2])
        _require(cyl.return_pressure_pa <= p_b < cyl.relief_pressure_pa,
                 "Scenario.initial_pressure_a_pa",
                 "a pressure whose holding rod-side pressure lies in [return_pressure_pa, "
                 f"relief_pressure_pa) (it needs p_b = {p_b:.4g} Pa)", self.initial_pressure_a_pa)

    def _check_unused_sections(self) -> None:
        """A section the chosen controller does not read must be left at its defaults."""
        if self.controller == "test_law":
            unused = {"reference": Reference(), "nmpc": Nmpc(), "estimator": Estimator()}
            reason = ("its defaults: controller: test_law tracks test_law.theta1_rad and reads no world "
                      "reference, NMPC or estimator settings: set controller: nmpc, or remove "
                      "the section")
        else:
            unused = {"test_law": TestLaw()}
            reason = ("its defaults: controller: nmpc (the default) tracks the reference and ignores "
                      "test_law: set controller: test_law, or remove the section")
        for name, default in unused.items():
            _require(getattr(self, name) == default, f"Scenario.{name}", reason,
                     getattr(self, name))

    def model_params(self) -> MachineParams:
        """The controller's machine parameters: `model` (or, unset, `plant`) with
        `model_error` applied."""
        base = self.model if self.model is not None else self.plant
        return apply_model_error(base, self.model_error) if self.model_error else base

    def measurement_delay_steps(self) -> int:
        """Delays.measurement_s in sensor sample periods."""
        return round(self.delays.measurement_s / self.sensors.sample_period_s)

    def measurement_age_s(self) -> float:
        """How old a sensed value is when the NMPC reads it at t_k: one sample period (the
        newest sample's hold) plus the bus delay; 0 without sensors."""
        if not self.sensors.enabled:
            return 0.0
        return (1 + self.measurement_delay_steps()) * self.sensors.sample_period_s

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
        _require(delays.valve_dead_time_s < self.nmpc.sample_time_s,
                 "Delays.valve_dead_time_s",
                 f"a dead time in [0, nmpc.sample_time_s = {self.nmpc.sample_time_s}) s",
                 delays.valve_dead_time_s)
        if sensors.enabled and self.controller == "nmpc":
            ratio = self.nmpc.sample_time_s / sensors.sample_period_s
            _require(abs(ratio - round(ratio)) < 1e-9, "SensorParams.sample_period_s",
                     f"a period that divides nmpc.sample_time_s = {self.nmpc.sample_time_s} s",
                     sensors.sample_period_s)

    def _starts_on_reference(self) -> bool:
        return self.controller == "nmpc" and self.start_on_reference

    def initial_conditions(self) -> InitialConditions:
        """The state the run starts from at t = 0, derived from the fields (none is changed).

        The body: on the knots' spline at t = 0, or with the terrain enabled resting on the
        original ground at x_m[0], driving at speed_m_s. Joint 1: initial_theta1_rad, or with
        start_on_reference (NMPC) the angle that puts the edge on its reference.
        """
        motion = self.body_motion
        if motion.terrain.enabled:
            grid, heights = motion.terrain.original_ground()
            z, pitch = track_pose(grid_ground(grid, heights), motion.x_m[0],
                                  motion.terrain.track_length_m)
            pose = np.array([motion.x_m[0], float(z), float(pitch)])
            velocity = np.array([motion.speed_m_s, 0.0, 0.0])
        else:
            path = motion.path()
            pose, velocity = path.evaluate(0.0, 0), path.evaluate(0.0, 1)
        theta = self.initial_theta1_rad
        if self._starts_on_reference():
            ref = self.reference
            desired = ref.desired_elevation()
            for _ in range(5):  # the edge's world x depends on theta1 (space domain)
                edge_x = edge_in_world(self.plant.arm, pose, theta)[0]
                theta = float(joint_angle_for_edge_elevation(
                    self.plant.arm, pose, desired.at_edge(0.0, edge_x)[0])[0])
        return InitialConditions(pose, velocity, theta,
                                 edge_in_world(self.plant.arm, pose, theta))

    def _check_reach(self, lo: float, hi: float) -> None:
        """Every desired elevation must be reachable within the stroke from the body's heights
        and pitches over the run (checked at each body-motion extreme)."""
        motion = self.body_motion
        poses = np.array([[0.0, z, p] for z in (min(motion.z_m), max(motion.z_m))
                          for p in (min(motion.pitch_rad), max(motion.pitch_rad))])
        for elevation in self.reference.elevation_m:
            theta, ok = joint_angle_for_edge_elevation(self.plant.arm, poses, elevation)
            _require(bool(np.all(ok) and np.all((theta > lo) & (theta < hi))),
                     "Reference.elevation_m",
                     f"elevations the blade can reach: joint angles inside ({lo:.4f}, {hi:.4f}) "
                     f"rad for every body pose of the run, but {elevation} m needs "
                     f"{np.round(theta, 4).tolist()} rad", self.reference.elevation_m)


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


def _wrong_type(schema, data, path: str) -> str | None:
    """The first field of `data` whose value does not fit the dataclass `schema`'s type, as a
    message naming it (the YAML loader's own message does not name the field)."""
    if not (dataclasses.is_dataclass(schema) and isinstance(data, dict)):
        return None
    hints = typing.get_type_hints(schema)
    for name, value in data.items():
        hint = hints.get(name)
        where = f"{path}.{name}" if path else f"{schema.__name__}.{name}"
        if hint is None:
            continue
        if dataclasses.is_dataclass(hint):
            found = _wrong_type(hint, value, f"{hint.__name__}")
        elif hint is float:
            found = None if isinstance(value, (int, float)) and not isinstance(value, bool) \
                else f"{where} = {value!r} has the wrong type: accepted a number"
        elif hint is int or hint is bool or hint is str:
            found = None if type(value) is hint else \
                f"{where} = {value!r} has the wrong type: accepted {hint.__name__}"
        elif typing.get_origin(hint) is list:
            ok = isinstance(value, list) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            found = None if ok else f"{where} = {value!r} has the wrong type: accepted a list " \
                "of numbers"
        else:
            found = None
        if found:
            return found
    return None


def _read_scenario_text(filename: str) -> str:
    """The file's text, or an error that says what is wrong with which file."""
    path = Path(filename)
    if path.is_dir():
        raise ValueError(f"scenario file {filename!r} is a directory, not a YAML file")
    if path.exists() and not path.is_file():
        raise ValueError(f"scenario file {filename!r} is not a regular file")
    if not path.is_file():
        raise FileNotFoundError(f"scenario file {filename!r} does not exist")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ValueError(f"scenario file {filename!r} is not a UTF-8 text (YAML) file: byte "
                         f"{error.start} cannot be decoded") from error


def load_scenario(filename: str | None = None, data: str | None = None,
                  overrides: dict[str, object] | None = None) -> Scenario:
    """Loads and validates a scenario from a YAML file or string, with `overrides` (dotted
    field path -> value: YAML text, or a number, boolean or list) set on top. Unknown keys,
    wrong types and out-of-range values raise an error naming the field."""
    where = f"scenario file {filename!r}" if filename is not None else "scenario data"
    text = _read_scenario_text(filename) if filename is not None else data
    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ValueError(f"{where} is not valid YAML{at}: {problem}") from error
    if tree is None:
        raise ValueError(f"{where} is empty: a scenario needs at least one field, e.g. "
                         "'name: my_run'")
    if not isinstance(tree, dict):
        raise ValueError(f"{where} must be a mapping of fields (name: ..., nmpc: ...), not a "
                         f"{type(tree).__name__}")
    try:
        check_keys(Scenario, tree)
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from error
    if overrides:
        overrides_yaml(Scenario, overrides)  # bad paths first, before the file's values
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except (ValueError, TypeError, RuntimeError, yaml.YAMLError) as error:
        raise ValueError(_wrong_type(Scenario, tree, "") or f"{where}: {error}") from error
    return with_overrides(scenario, overrides)


def with_overrides(scenario: Scenario, overrides: dict[str, object]) -> Scenario:
    """A copy of the scenario with the fields at the dotted paths set (values as for
    `load_scenario`), validated."""
    if not overrides:
        return validate_tree(copy.deepcopy(scenario))
    if scenario.model is None and any(path.startswith("model.") for path in overrides):
        # The model follows the plant: a change of one of its fields starts from the plant's.
        scenario = dataclasses.replace(scenario, model=copy.deepcopy(scenario.plant))
    return validate_tree(_load_overrides(scenario, overrides_yaml(Scenario, overrides)))


def _load_overrides(scenario: Scenario, override_text: str) -> Scenario:
    try:
        return yaml_load_typed(schema=Scenario, data=override_text, defaults=scenario)
    except (ValueError, TypeError, RuntimeError, yaml.YAMLError) as error:
        message = _wrong_type(Scenario, yaml.safe_load(override_text), "")
        raise ValueError(f"override: {message or error}") from error


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as YAML, every field written out (for the run's output folder)."""
    return yaml_dump_typed(scenario)
