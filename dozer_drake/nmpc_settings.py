"""The NMPC's settings as typed data, one dataclass per part (paper Sec. III-IV):

- `OcpSettings` (`nmpc.problem`): the optimal control problem of eqs. 13-15, read by
  control/ocp.py (`Ocp.from_settings`);
- `PredictionModelSettings` (`nmpc.model`): the prediction model's discretisation and
  smoothing, read by model/backends.py (`make_prediction_model`);
- `TimingSettings` (`nmpc.timing`): the sample time, the solve's deadline and when its command
  acts, read by the controller and the backends (their time limits);
- the solver (`nmpc.solver`), a typed union of one dataclass per solver, chosen in YAML by its
  tag: `!Snopt {...}` (the default, also an untagged mapping), `!Ipopt`, `!Rti`, `!Casadi`,
  `!Acados`. A field that only one solver reads lives on that solver's class, so it cannot be
  set on another. control/backends.py maps the solvers' short names ("snopt", "rti",
  "casadi-sqp-gn", ...) to these;
- `PreviewerSettings` (`nmpc.previewer`): the reference previewer (Sec. IV).

The horizons, weights and sample time default to the paper's; the fields on how the solves run
(tolerances, limits, warm start, preconditioner refresh, joint-range constraint, deadline) are
this implementation's. Every class checks its fields on construction (`__post_init__`, run again
after loading by scenario.validate_tree) and names the field and the accepted range.

Data: imports no model, control or system module. No `from __future__ import annotations`:
pydrake's `yaml_load_typed` reads the annotations as real types.
"""

import math
import typing
from dataclasses import dataclass, field

from dozer_drake.parameters import _require

CASADI_METHODS = ("ipopt", "ipopt-mx", "sqp-gn", "sqp-gn-jit")
"""The CasADi peer's methods (control.casadi_backend): solver names "casadi-<method>"."""
ACADOS_NLP_SOLVERS = ("rti", "sqp")
"""The acados peer's NLP solvers (control.acados_backend): solver names "acados-<nlp_solver>"."""


def _integer_in(obj, name: str, lo: int, hi: float, accepted: str | None = None) -> None:
    value = getattr(obj, name)
    _require(isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi,
             f"{type(obj).__name__}.{name}", accepted or f"an integer in [{lo}, {hi}]", value)


def _one_of(obj, name: str, choices: tuple[str, ...]) -> None:
    _require(getattr(obj, name) in choices, f"{type(obj).__name__}.{name}",
             " or ".join(", ".join(repr(c) for c in choices).rsplit(", ", 1)), getattr(obj, name))


def _positive_number(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0,
                 f"{type(obj).__name__}.{name}", "a value > 0", value)


@dataclass
class OcpSettings:
    """The optimal control problem of eqs. (13)-(15): horizons, weights, constraint mode."""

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
    cost_scale: float = 1.0e3
    """Constant factor on the cost (same minimiser; values near one for the tolerances)."""
    joint_range_constraint: str = "when_needed"
    """"when_needed": solve without the joint-range constraint first and again with it only
    if that plan leaves the joint range (the same solution whenever the constraint is
    inactive, at less cost); "always": every solve has it."""

    def __post_init__(self):
        _integer_in(self, "prediction_horizon", 2, 100)
        _integer_in(self, "control_horizon", 1, self.prediction_horizon)
        for name in ("q_weight", "r_weight", "w_weight"):
            _require(getattr(self, name) >= 0, f"OcpSettings.{name}", "a weight >= 0",
                     getattr(self, name))
        _positive_number(self, "q_growth", "cost_scale")
        _one_of(self, "joint_range_constraint", ("when_needed", "always"))


@dataclass
class PredictionModelSettings:
    """The prediction model f_d of eq. (13): its RK4 discretisation, the smoothing of its
    non-smooth terms, its gravity term and how it runs."""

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
    use_body_pitch: bool = False
    """Give the prediction model the measured body pitch in its gravity term (False: the paper's
    level-body eq. 1)."""
    backend: str = "numba"
    """How the prediction model runs: "numba" (compiled) or "numpy" (the reference). Both
    evaluate the same functions."""

    def __post_init__(self):
        _integer_in(self, "substeps", 3, 100)
        _require(0.002 <= self.friction_smoothing_m_s <= 0.1,
                 "PredictionModelSettings.friction_smoothing_m_s", "[0.002, 0.1] m/s",
                 self.friction_smoothing_m_s)
        _positive_number(self, "opening_smoothing", "limit_valve_smoothing_pa")
        _require(isinstance(self.use_body_pitch, bool), "PredictionModelSettings.use_body_pitch",
                 "true or false", self.use_body_pitch)
        _one_of(self, "backend", ("numba", "numpy"))


@dataclass
class TimingSettings:
    """When the NMPC solves and when its commands act."""

    sample_time_s: float = 0.04
    """Ts, in [0.005, 0.5] s."""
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

    @property
    def deadline_s(self) -> float:
        """The effective deadline (s): deadline_ms, or Ts / 2 for 0; inf for none."""
        return 0.5 * self.sample_time_s if self.deadline_ms == 0 else 1e-3 * self.deadline_ms

    def __post_init__(self):
        _require(0.005 <= self.sample_time_s <= 0.5, "TimingSettings.sample_time_s",
                 "[0.005, 0.5] s", self.sample_time_s)
        # The deadline and the release grid are checked against Ts here, in the part that
        # holds all three (no other part's field enters these checks).
        ts_ms = 1e3 * self.sample_time_s
        _require(self.deadline_ms == 0 or self.deadline_ms == math.inf
                 or 0 < self.deadline_ms <= ts_ms, "TimingSettings.deadline_ms",
                 f"0 (Ts / 2), inf (none) or a value in (0, {ts_ms:g}] ms", self.deadline_ms)
        _one_of(self, "command_timing", ("start", "measured", "next_sample"))
        _require(0.1 <= self.command_release_period_ms <= ts_ms / 2,
                 "TimingSettings.command_release_period_ms", f"[0.1, {ts_ms / 2:g}] ms",
                 self.command_release_period_ms)
        samples_per_release = ts_ms / self.command_release_period_ms
        _require(abs(samples_per_release - round(samples_per_release)) < 1e-6,
                 "TimingSettings.command_release_period_ms", f"a divisor of Ts = {ts_ms:g} ms "
                 "(the release grid must not meet the samples)", self.command_release_period_ms)


@dataclass
class _NlpSolver:
    """The options every NLP solver of the OCP has (SNOPT, IPOPT, the CasADi and acados peers)."""

    max_iterations: int = 100
    """Iteration limit per program solved (SNOPT major iterations, IPOPT iterations, the peers'
    SQP or IPOPT iterations), >= 1: a solve whose box-only plan leaves the joint range solves
    the constrained program after it, with a limit of its own (see
    OcpSettings.joint_range_constraint)."""
    optimality_tolerance: float = 1.0e-5
    """SNOPT major optimality tolerance / IPOPT tol / the peers' stationarity tolerance, on the
    cost scaled by cost_scale (> 0): a tighter one costs rollouts per solve without changing the
    closed loop's tracking."""
    warm_start_gauss_newton_steps: int = 1
    """Gauss-Newton steps that refine the shifted previous plan before the solver starts from
    it (box-only program), in [0, 20] (0: the shifted plan as is). It changes where the solver
    starts, not what it solves: a start closer to the minimum shortens the slowest solves."""

    def __post_init__(self):
        _integer_in(self, "max_iterations", 1, math.inf, "an integer >= 1")
        _positive_number(self, "optimality_tolerance")
        _integer_in(self, "warm_start_gauss_newton_steps", 0, 20)


@dataclass
class Snopt(_NlpSolver):
    """SNOPT through Drake's MathematicalProgram, on the Gauss-Newton-preconditioned programs
    (control.drake_backend). The default solver."""

    preconditioner_refresh_iterations: int = 15
    """Without the joint-range constraint (see OcpSettings.joint_range_constraint): a solve not
    converged after this many major iterations restarts from its iterate with the Gauss-Newton
    preconditioner recomputed there, within max_iterations in total (>= 0; 0: never). It
    shortens the longest solves (near velocity reversals, where the preconditioner of the
    starting point no longer fits the iterate); on a non-convex problem, though, any change of
    the solver's path may end in another local minimum."""

    def __post_init__(self):
        super().__post_init__()
        _integer_in(self, "preconditioner_refresh_iterations", 0, math.inf,
                    "an integer >= 0 (0: never)")


@dataclass
class Ipopt(_NlpSolver):
    """IPOPT (limited-memory Hessian) through Drake's MathematicalProgram
    (control.drake_backend)."""


@dataclass
class Rti:
    """The real-time iteration: Gauss-Newton QPs through MathematicalProgram
    (control.rti_backend). It always imposes the (linearised) joint range and starts from the
    shifted plan: no warm-start Gauss-Newton steps, no iteration limit beyond `iterations`."""

    iterations: int = 3
    """Gauss-Newton QPs per sample, in [1, 10] (in the preparation phase with `preparation`, on
    the predicted next state; else at the measured state): the first always; each further one
    (re-linearised at the last iterate) only if the last step moved an input by at least
    `step_tolerance` (the problem is still far from its optimum: near the velocity reversals)
    and the time left before the deadline exceeds twice the longest iteration so far. With the
    preparation they cost no feedback time: 3 took the trench's largest error from 2.14 mm
    (1 iteration) to 1.71 mm against SNOPT's 1.49 mm (issue 19, deadline off)."""
    preparation: bool = True
    """Split each sample into a preparation phase, run once the command is out (the
    Gauss-Newton iterations on the predicted next state, linearised in it too), and a feedback
    phase on the measurement that corrects that linearisation to first order and solves one
    QP, with no rollout. False: every iteration at the measured state, all of it before the
    command."""
    line_search: bool = True
    """Accept a QP step only if the true cost falls (and the true joint range holds), halving it
    up to 3 times (one rollout each; none: the plan stays). False: the full step, the classic
    real-time iteration, which oscillates near the trench's velocity reversals (max error
    6.8 mm against SNOPT's 1.47 mm; 2.1 mm with the line search)."""
    step_tolerance: float = 1.0e-3
    """No further iteration after a step that moved no input by this much (> 0): the valve's
    command resolution is far coarser."""
    qp_solver: str = "osqp"
    """The QP solver Drake ships that solves the QP where a bound binds: "osqp" or "clarabel"
    (elsewhere the unconstrained minimiser is the QP's solution, control.rti_backend)."""

    def __post_init__(self):
        _integer_in(self, "iterations", 1, 10)
        for name in ("preparation", "line_search"):
            _require(isinstance(getattr(self, name), bool), f"Rti.{name}", "true or false",
                     getattr(self, name))
        _positive_number(self, "step_tolerance")
        _one_of(self, "qp_solver", ("osqp", "clarabel"))


@dataclass
class Casadi(_NlpSolver):
    """The benchmark's CasADi peer on the same OCP (control.casadi_backend; the `casadi`
    extra)."""

    method: str = "ipopt"
    """"ipopt" (exact Hessian, fully expanded SX graph), "ipopt-mx" (the same on an MX graph
    calling one SX step function), "sqp-gn" (Gauss-Newton SQP with qrqp, interpreted) or
    "sqp-gn-jit" (the same compiled by gcc)."""

    def __post_init__(self):
        super().__post_init__()
        _one_of(self, "method", CASADI_METHODS)


@dataclass
class Acados(_NlpSolver):
    """The benchmark's acados peer on the same OCP (control.acados_backend; the `acados`
    extra): Gauss-Newton, HPIPM, generated C."""

    nlp_solver: str = "rti"
    """"rti" (SQP real-time iteration) or "sqp" (full SQP with a merit line search)."""
    preparation: bool = True
    """nlp_solver "rti" only: acados's own preparation phase after each command and feedback
    phase on the measurement (False: both phases in the solve)."""

    def __post_init__(self):
        super().__post_init__()
        _one_of(self, "nlp_solver", ACADOS_NLP_SOLVERS)
        _require(isinstance(self.preparation, bool), "Acados.preparation", "true or false",
                 self.preparation)


Solver = typing.Union[Snopt, Ipopt, Rti, Casadi, Acados]
"""The solver settings, one variant per solver: YAML picks one by its tag (`!Rti {}`); an
untagged mapping is the first, Snopt."""


@dataclass
class PreviewerSettings:
    """The reference previewer of Sec. IV (systems.previewer, systems.terrain)."""

    kind: str = "paper"
    """"paper": body poses over the horizon by eq. (17)'s constant rates; "terrain": predicted
    from the ground already cut under the tracks' path (needs body_motion.terrain.enabled)."""
    ik_iterations: int = 0
    """Refinements of the edge's world x in the space-domain preview, in [0, 10] (0: the
    paper's blade pose held from the start of the horizon)."""
    rate_filter_time_constant_s: float = 0.0
    """Smooth the body rates the previewer extrapolates the body pose by (eq. 17) through a
    critically damped tracking filter of this time constant (s; systems.body_rate_filter),
    0 or in [0.02, 2]: it removes a gyro's white noise, which the horizon turns into preview
    jitter (0.86 mrad/s per sample: 0.35 mrad of preview angle at the horizon's end), without
    lagging a rate that changes steadily. 0: the rates as read (the paper)."""

    extrapolation: str = "constant_rate"
    """"paper" kind only: "constant_rate" (eq. 17, the paper) or "constant_acceleration": the
    body poses over the horizon at the rate filter's accelerations as well (needs
    rate_filter_time_constant_s > 0, whose second state they are). Constant rates leave the
    pitch 8 mrad off at the horizon's end while the body pitches into the trench."""

    def __post_init__(self):
        _one_of(self, "kind", ("paper", "terrain"))
        _integer_in(self, "ik_iterations", 0, 10)
        _one_of(self, "extrapolation", ("constant_rate", "constant_acceleration"))
        _require(self.extrapolation == "constant_rate" or (
            self.kind == "paper" and self.rate_filter_time_constant_s > 0),
            "PreviewerSettings.extrapolation", "'constant_rate' unless kind is 'paper' and "
            "rate_filter_time_constant_s > 0 (the accelerations are the rate filter's)",
            self.extrapolation)
        tau = self.rate_filter_time_constant_s
        _require(isinstance(tau, (int, float)) and (tau == 0 or 0.02 <= tau <= 2),
                 "PreviewerSettings.rate_filter_time_constant_s", "0 (none) or [0.02, 2] s",
                 tau)


@dataclass
class Nmpc:
    """The NMPC of paper Sec. III and its previewer (Sec. IV), by part: each part goes to the
    code that reads it (the controller hands them on, never this whole object)."""

    problem: OcpSettings = field(default_factory=OcpSettings)
    model: PredictionModelSettings = field(default_factory=PredictionModelSettings)
    timing: TimingSettings = field(default_factory=TimingSettings)
    solver: Solver = field(default_factory=Snopt)
    """One of !Snopt (default), !Ipopt, !Rti, !Casadi, !Acados, each with its own options."""
    previewer: PreviewerSettings = field(default_factory=PreviewerSettings)
