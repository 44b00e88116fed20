"""The real-time iteration (RTI): one Gauss-Newton QP per sample (nmpc.solver: !Rti).

The scheme acados made standard (Diehl, Bock, Schloeder 2005): instead of solving the NLP of
eqs. (13)-(15) to convergence, each sample takes one Gauss-Newton step of it from the shifted
previous plan u_s. With S = d theta / d u and theta from one compiled rollout with
sensitivities at (x0, u_s), the step du solves the QP

    min_du  1/2 du^T H du + g^T du,   H = 2 S^T W S + 2 R D^T D + floor I,  g = grad J(u_s),
    s.t.    -1 - u_s <= du <= 1 - u_s                  (the input box, exact)
            lo - theta <= S du <= hi - theta           (the joint range, linearised),

and the plan is u_s + du (ShootingProblem gives H, g, theta and S: the same model, cost and
floor as the NLP solvers). `Rti.iterations` > 1 repeats the step from the new plan (a few
SQP iterations) while the deadline leaves time and the last step moved an input by at least
`Rti.step_tolerance`.

Preparation and feedback (Rti.preparation, the default). In single shooting the measured
state enters every predicted angle, so the linearisation depends on it. Once a sample's command
is out, the preparation phase (`prepare`) predicts the next sample's state x^0 = f_d(x0, u_0)
and takes the `Rti.iterations` Gauss-Newton iterations on that predicted problem (the
advanced-step RTI of Nurkanovic et al. 2019), its last rollout with d theta / d x0 too. The
feedback phase, when the measurement x0 arrives, does no rollout: theta is corrected to first
order, theta(x0) = theta(x^0) + d theta / d x0 (x0 - x^0), the cost's gradient is evaluated
there with the newly previewed reference (eq. 15 is quadratic in theta: the reference enters
exactly), and one QP is solved. Only the feedback delays the command (the record's wall_ms, what
TimingSettings.deadline_ms bounds); the preparation's time is the record's preparation_ms. Without a
prepared linearisation (the first sample, a preparation stopped at its deadline, or
Rti.preparation False) every iteration runs at the measured state, in the feedback.
What does not depend on the measurement at all is prepared once, at construction: the QP is
built once with MathematicalProgram and each solve only updates its coefficients (no program is
built in the loop).

The QP is strictly convex, so where its unconstrained minimiser -H^-1 g keeps the box and the
linearised joint range, that is its solution (`unconstrained_step`; H^-1 is prepared with the
linearisation): OSQP is called only where a bound binds. On the trench and the stationary
scenario no feedback needed it, and the feedback's CPU time fell from 0.63 to 0.30 ms median
(issue 19; OSQP's set-up through MathematicalProgram, its solution and the finiteness checks
before it were half of it).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, OsqpSolver, SolverOptions

from dozer_drake.control.ocp import (INPUT_BOUNDS, DeadlineReached, Ocp, ProgramResult,
                                     ShootingProblem, all_finite)
from dozer_drake.control.records import QP_FAILED
from dozer_drake.nmpc_settings import Rti, TimingSettings

UNCONSTRAINED = "kSolutionFound"
"""The status of a QP solved by its unconstrained minimiser (no bound active): the solution
result MathematicalProgram's solvers report for a solved QP."""

QP_TOLERANCE = 1e-7
"""OSQP's eps_abs/eps_rel and Clarabel's tolerances: OSQP's default 1e-3 is loose on the
cost's scale (cost_scale 1e3): its error in du would be a visible wobble of the command."""


def make_qp_solver(settings: Rti, timing: TimingSettings):
    """The QP solver of settings.qp_solver and its options (quiet; OSQP without polishing,
    which prints on every solve whatever its verbosity; timing.deadline_s: OSQP's backstop
    time limit)."""
    options = SolverOptions()
    if settings.qp_solver == "osqp":
        solver = OsqpSolver()
        for name, value in (("verbose", 0), ("polishing", 0), ("eps_abs", QP_TOLERANCE),
                            ("eps_rel", QP_TOLERANCE)):
            options.SetOption(solver.id(), name, value)
        if math.isfinite(timing.deadline_s):  # a backstop: the QP is tens of us
            options.SetOption(solver.id(), "time_limit", timing.deadline_s)
    elif settings.qp_solver == "clarabel":
        solver = ClarabelSolver()
        options.SetOption(solver.id(), "verbose", False)
        for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
            options.SetOption(solver.id(), name, QP_TOLERANCE)
    else:
        raise ValueError(f"Rti.qp_solver = {settings.qp_solver!r}: accepted 'osqp' or "
                         "'clarabel'")
    return solver, options


def unconstrained_step(hessian, gradient, plan, theta, sens, box, joint_range,
                       hessian_inverse=None):
    """The QP's solution -H^-1 g where it keeps the box (plan + du) and the linearised joint
    range (theta + S du), else None (a bound is active, or a part is not finite: every
    comparison with NaN is false).

    The QP is strictly convex (H has the floor on its diagonal), so where its unconstrained
    minimiser is feasible that is its solution, exactly: a 5 x 5 solve instead of OSQP's set-up
    and iterations through MathematicalProgram, on most samples (no bound is active away from
    the input limits and the stops). With hessian_inverse (H^-1, prepared) the solve is a
    product."""
    if hessian_inverse is not None:
        step = -(hessian_inverse @ gradient)
    else:
        try:
            step = -np.linalg.solve(hessian, gradient)
        except np.linalg.LinAlgError:
            return None
    moved = theta + sens @ step
    target = plan + step
    if ((target >= box[0]).all() and (target <= box[1]).all()
            and (moved >= joint_range[0]).all() and (moved <= joint_range[1]).all()):
        return step
    return None


@dataclass(frozen=True)
class PreparedIteration:
    """The preparation phase's linearisation of the next solve, at a predicted model state."""

    x0: np.ndarray
    """The predicted model state x^0 the linearisation is at."""
    plan: np.ndarray
    """The inputs it is at (Nc): the feedback's QP steps from them."""
    theta: np.ndarray
    """Predicted theta_1..theta_Np at (x^0, plan)."""
    input_sensitivity: np.ndarray
    """d theta_k / d u_j (Np x Nc)."""
    state_sensitivity: np.ndarray
    """d theta_k / d x0 (Np x 6)."""
    hessian: np.ndarray
    """The Gauss-Newton Hessian of the cost at plan (Nc x Nc)."""
    gradient: np.ndarray
    """The predicted problem's cost gradient at plan (Nc): what the feedback takes as
    stationary (see `feedback`)."""
    hessian_inverse: np.ndarray
    """The inverse of `hessian` (Nc x Nc), prepared: the feedback's QP step where no bound
    binds is then one product (`unconstrained_step`)."""

    @staticmethod
    def _layout(prediction_horizon: int, control_horizon: int):
        """The fields' shapes in `to_vector` order (after its leading marker)."""
        np_, nc = prediction_horizon, control_horizon
        return (("x0", (6,)), ("plan", (nc,)), ("theta", (np_,)),
                ("input_sensitivity", (np_, nc)), ("state_sensitivity", (np_, 6)),
                ("hessian", (nc, nc)), ("gradient", (nc,)), ("hessian_inverse", (nc, nc)))

    @staticmethod
    def size(prediction_horizon: int, control_horizon: int) -> int:
        """The length of `to_vector` (its first entry marks a vector holding one)."""
        return 1 + sum(math.prod(shape) for _, shape in
                       PreparedIteration._layout(prediction_horizon, control_horizon))

    def to_vector(self) -> np.ndarray:
        return np.concatenate([[1.0]] + [np.ravel(getattr(self, name)) for name, _ in
                                         self._layout(*self.input_sensitivity.shape)])

    @classmethod
    def from_vector(cls, vector, prediction_horizon: int, control_horizon: int):
        """The linearisation a vector holds (views into it), or None (`none_vector`)."""
        vector = np.asarray(vector, dtype=float)
        if vector[0] != 1.0:
            return None
        values, offset = {}, 1
        for name, shape in cls._layout(prediction_horizon, control_horizon):
            count = math.prod(shape)
            values[name] = vector[offset:offset + count].reshape(shape)
            offset += count
        return cls(**values)

    @staticmethod
    def none_vector(prediction_horizon: int, control_horizon: int) -> np.ndarray:
        """The vector that holds no linearisation."""
        return np.zeros(PreparedIteration.size(prediction_horizon, control_horizon))


class RtiBackend:
    """Gauss-Newton QPs of the OCP through MathematicalProgram (settings: nmpc_settings.Rti).

    An OcpBackend: `solve_program` takes the QP step(s) from `start`. The linearised joint
    range costs the QP little, so it is always imposed (`always_constrained`: solve_ocp then
    starts from the shifted plan and solves once, with no separate joint-range check).
    """

    counts_iterations = False
    always_constrained = True
    prepares = True
    """The controller calls `prepare` after each command (with Rti.preparation)."""

    def __init__(self, ocp: Ocp, settings: Rti, timing: TimingSettings):
        self._ocp = ocp
        self._settings = settings
        self._solver, self._options = make_qp_solver(settings, timing)
        nc, np_ = ocp.control_horizon, ocp.prediction_horizon
        prog = MathematicalProgram()
        self._step = prog.NewContinuousVariables(nc, "du")
        self._cost = prog.AddQuadraticCost(np.eye(nc), np.zeros(nc), self._step,
                                           is_convex=True)
        self._box = prog.AddBoundingBoxConstraint(-np.ones(nc), np.ones(nc), self._step)
        self._joint = prog.AddLinearConstraint(np.zeros((np_, nc)), -np.ones(np_),
                                               np.ones(np_), self._step)
        self._prog = prog

    def prepared_vector(self, prepared: PreparedIteration | None) -> np.ndarray:
        """What the controller's Context keeps of a preparation (None: the vector of none)."""
        ocp = self._ocp
        if prepared is None:
            return PreparedIteration.none_vector(ocp.prediction_horizon, ocp.control_horizon)
        return prepared.to_vector()

    def prepared_from_vector(self, vector) -> PreparedIteration | None:
        return PreparedIteration.from_vector(vector, self._ocp.prediction_horizon,
                                             self._ocp.control_horizon)

    def solver_options(self) -> dict:
        return {"qp_solver": self._settings.qp_solver,
                "rti_iterations": self._settings.iterations,
                **self._options.options}

    def qp_step(self, problem: ShootingProblem, plan):
        """The Gauss-Newton QP at `plan`: (du or None if the QP failed, the status, the GN
        model's cost at plan + du)."""
        theta, sens = problem.trajectory(plan)
        cost, gradient = problem.cost_and_gradient(plan)
        return self._solve_qp(plan, theta, sens, cost, gradient,
                              problem.gauss_newton_hessian(plan))

    def _solve_qp(self, plan, theta, sens, cost, gradient, hessian, hessian_inverse=None):
        """The Gauss-Newton QP of a linearisation theta + S du at `plan` (see qp_step):
        `unconstrained_step` where no bound binds, else OSQP (or Clarabel)."""
        lo, hi = INPUT_BOUNDS
        joint_lo, joint_hi = self._ocp.joint_range
        step = unconstrained_step(hessian, gradient, plan, theta, sens, (lo, hi),
                                  (joint_lo, joint_hi), hessian_inverse)
        if step is not None:
            return step, UNCONSTRAINED, float(cost + gradient @ step
                                              + 0.5 * step @ hessian @ step)
        if not all_finite(theta, sens, gradient, hessian):
            # A diverged rollout (see prediction.py's limit of validity); Drake's coefficient
            # updates would abort the process on it.
            return None, QP_FAILED, math.nan
        self._cost.evaluator().UpdateCoefficients(hessian, gradient, cost,
                                                  is_convex=True)
        self._box.evaluator().set_bounds(lo - plan, hi - plan)
        self._joint.evaluator().UpdateCoefficients(sens, joint_lo - theta, joint_hi - theta)
        result = self._solver.Solve(self._prog, None, self._options)
        step = result.GetSolution(self._step)
        if not (result.is_success() and np.isfinite(step).all()):
            return None, result.get_solution_result().name, math.nan
        return step, result.get_solution_result().name, float(result.get_optimal_cost())

    def feedback(self, problem: ShootingProblem, prepared: PreparedIteration) -> ProgramResult:
        """The feedback phase: the prepared linearisation corrected to the measured state, and
        one QP from the prepared plan (no rollout).

        The prepared plan is taken as the predicted problem's optimum: the QP's gradient is the
        measured problem's less the predicted one's, g(x0) - g(x^0) (a first-order change with
        the measurement and the newly previewed reference), so the step is the plan's response
        to what the measurement brought, with the box and the joint range (linearised at the
        measured state) exact. What the preparation's line-searched iterations have not yet
        converged stays for the next samples' preparations: an unguarded full Gauss-Newton step
        here would oscillate near the velocity reversals, as the classic RTI does."""
        theta = prepared.theta + prepared.state_sensitivity @ (problem.data.x0 - prepared.x0)
        cost, gradient = problem.cost_and_gradient_of(theta, prepared.input_sensitivity,
                                                      prepared.plan)
        step, status, predicted = self._solve_qp(prepared.plan, theta,
                                                 prepared.input_sensitivity, cost,
                                                 gradient - prepared.gradient, prepared.hessian,
                                                 prepared.hessian_inverse)
        if step is None:
            return ProgramResult(plan=prepared.plan, success=False, status=status,
                                 cost=math.nan, iteration_limited=False, iterations=0)
        return ProgramResult(plan=np.clip(prepared.plan + step, *INPUT_BOUNDS), success=True,
                             status=status, cost=predicted, iteration_limited=False,
                             iterations=0)

    def prepare(self, problem: ShootingProblem, start) -> PreparedIteration | None:
        """The preparation phase on the predicted problem (made with state_sensitivity): its
        Gauss-Newton iterations from `start`, then the linearisation at their plan (None if
        its deadline stopped it or a rollout diverged)."""
        try:
            result = self.iterate(problem, start)
            plan = result.plan if result.success else np.clip(start, *INPUT_BOUNDS)
            theta, sens = problem.trajectory(plan)
            state_sensitivity = problem.theta_state_sensitivity(plan)
        except DeadlineReached:
            return None
        _, gradient = problem.cost_and_gradient_of(theta, sens, plan)
        hessian = problem.gauss_newton_hessian_of(sens)
        if not all_finite(theta, sens, state_sensitivity, hessian, gradient):
            return None
        hessian_inverse = np.linalg.inv(hessian)  # SPD: the floor is on its diagonal
        return PreparedIteration(np.array(problem.data.x0, dtype=float), np.array(plan),
                                 theta.copy(), sens.copy(), state_sensitivity.copy(), hessian,
                                 gradient, hessian_inverse)

    @staticmethod
    def _line_search(problem: ShootingProblem, plan, step, halvings: int = 3):
        """The first of plan + a step, a = 1, 1/2, ..., 2^-halvings, that lowers the true cost
        and keeps the true joint range (each one rollout; the accepted one's linearisation
        is the next iteration's): (plan, cost), the plan itself if none does."""
        current = problem.cost(plan)
        for halving in range(halvings + 1):
            candidate = np.clip(plan + 0.5**halving * step, *INPUT_BOUNDS)
            cost = problem.cost(candidate)
            if cost < current and problem.within_joint_range(candidate):
                return candidate, cost
        return plan, current

    def solve_program(self, problem: ShootingProblem, start, constrained: bool) -> ProgramResult:
        """The feedback phase of a prepared solve, or `iterate` at the measured state."""
        if problem.prepared is not None:
            return self.feedback(problem, problem.prepared)
        return self.iterate(problem, start)

    def iterate(self, problem: ShootingProblem, start) -> ProgramResult:
        """Up to Rti.iterations Gauss-Newton QPs (with the line search) from `start`."""
        plan = np.clip(np.asarray(start, dtype=float), *INPUT_BOUNDS)
        status, cost, done, longest = QP_FAILED, math.nan, 0, 0.0
        for _ in range(self._settings.iterations):
            if done and problem.remaining_s() < 2.0 * longest:
                break
            begin = time.perf_counter()
            step, qp_status, predicted = self.qp_step(problem, plan)
            if step is None:  # the first QP's failure fails the solve; a later one ends it
                status = status if done else qp_status
                break
            candidate, cost = np.clip(plan + step, *INPUT_BOUNDS), predicted
            if self._settings.line_search:
                candidate, cost = self._line_search(problem, plan, step)
            plan, status = candidate, qp_status
            done += 1
            longest = max(longest, time.perf_counter() - begin)
            if np.max(np.abs(step)) < self._settings.step_tolerance:
                break  # converged: a further iteration would not move the command
        return ProgramResult(plan=plan, success=done > 0, status=status, cost=cost,
                             iteration_limited=False, iterations=done)
