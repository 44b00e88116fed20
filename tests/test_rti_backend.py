"""RtiBackend (control/rti_backend.py) on real ShootingProblems: several Gauss-Newton
iterations, the step-tolerance and deadline breaks, the QP's failures, the line search, and
the failure paths of the preparation and feedback phases. Expected values come from the
problem's own cost and derivatives at the plans (fresh problems, so no cache is shared), from
an independent Newton solve, and from hand-built steps, not from the backend's outputs."""

import dataclasses
import math
import time

import numpy as np
import pytest

from nmpc_states import holding_state_pa, to_model

from dozer_drake.control.ocp import DEADLINE_RESERVE_S, INPUT_BOUNDS
from dozer_drake.control.records import QP_FAILED
from dozer_drake.model import physics
from dozer_drake.parameters import MachineParams
from dozer_drake.nmpc_settings import Nmpc, Rti, TimingSettings
from dozer_drake.systems.nmpc import NmpcController

P = MachineParams()
JOINT_RANGE = physics.joint_range(P.arm, P.cylinder)
RTI = Nmpc(solver=Rti(), timing=TimingSettings(deadline_ms=math.inf))
NP, NC = RTI.problem.prediction_horizon, RTI.problem.control_horizon
TOLERANCE = RTI.solver.step_tolerance
X_REST = to_model(holding_state_pa(0.05))
STEP_UP = np.full(NP, 0.07)
"""0.02 rad above the blade at rest: from u = 0 Gauss-Newton needs 5 iterations (the box
binds, the first steps are long), so every count up to 4 is a count of iterations done."""
SMALL = np.linspace(0.0503, 0.052, NP)
"""A small ramp: its optimum lies inside the box and the joint range."""
SMALL_START = np.array([-0.05, -0.04, -0.03, -0.02, -0.02])
UNREACHABLE_RANGE = (0.2, 0.3)
"""A joint range the blade at 0.05 rad cannot enter within one sample: the QP's linearised
range constraint is infeasible (checked by hand in the tests that use it)."""
SLOW_ROLLOUT_S = 0.05
"""R, the rollout time the deadline tests impose (sleeping): their deadlines are multiples of
it, which leave a loaded machine 1.5 R or more of delay before the outcome could change."""


@pytest.fixture(scope="module")
def controllers():
    """Controllers by (Rti.iterations, joint range, QP solver), built once (the model
    compiles)."""
    built = {}

    def get(iterations=1, joint_range=JOINT_RANGE, qp_solver="osqp"):
        key = (iterations, joint_range, qp_solver)
        if key not in built:
            solver = dataclasses.replace(RTI.solver, iterations=iterations, qp_solver=qp_solver)
            built[key] = NmpcController(P, dataclasses.replace(RTI, solver=solver), joint_range)
        return built[key]

    return get


def _spy_qp_steps(backend, monkeypatch, fail_from=None):
    """Record (plan, step) of every QP the backend solves; from the call numbered fail_from
    (0-based) on, report the QP as failed by the solver instead of solving it."""
    calls = []
    original = backend.qp_step

    def qp_step(problem, plan):
        if fail_from is not None and len(calls) >= fail_from:
            calls.append((np.array(plan), None))
            return None, "kInfeasibleConstraints", math.nan
        step, status, predicted = original(problem, plan)
        calls.append((np.array(plan), step))
        return step, status, predicted

    monkeypatch.setattr(backend, "qp_step", qp_step)
    return calls


def _slow_rollouts(controller, monkeypatch):
    """Every rollout (with or without d theta / d x0) takes at least SLOW_ROLLOUT_S."""
    for name in ("rollout_with_sensitivity", "rollout_with_state_sensitivity"):
        original = getattr(controller.model, name)

        def slow(*args, _original=original, **kwargs):
            result = _original(*args, **kwargs)
            time.sleep(SLOW_ROLLOUT_S)
            return result

        monkeypatch.setattr(controller.model, name, slow)


def _newton_optimum(problem, start, iterations=8):
    """The unconstrained optimum by Newton's method on the problem's exact gradient with a
    central-difference Hessian (neither Gauss-Newton nor a QP)."""
    plan, eps = np.array(start, dtype=float), 1e-6
    for _ in range(iterations):
        _, gradient = problem.cost_and_gradient(plan)
        hessian = np.column_stack([(problem.cost_and_gradient(plan + eps * e)[1]
                                    - problem.cost_and_gradient(plan - eps * e)[1]) / (2 * eps)
                                   for e in np.eye(plan.size)])
        plan = plan - np.linalg.solve(0.5 * (hessian + hessian.T), gradient)
    return plan


@pytest.fixture(scope="module")
def small_optimum(controllers):
    controller = controllers()
    # Newton from near it (from SMALL_START, across the valve's deadband, the Hessian is not
    # yet positive definite): where a few Gauss-Newton steps lead, the gradient there 1.9.
    optimum = _newton_optimum(controller.problem_at(X_REST, SMALL),
                              [-0.27, -0.25, -0.21, -0.2, -0.2])
    _, gradient = controller.problem_at(X_REST, SMALL).cost_and_gradient(optimum)
    assert np.max(np.abs(gradient)) < 1e-8  # converged
    assert np.all(np.abs(optimum) < 0.5)  # inside the box: the unconstrained optimum is it
    return optimum


def _accepted_fraction(before, after, step):
    """a with after = clip(before + a step), a among the line search's 1, 1/2, 1/4, 1/8."""
    for a in (1.0, 0.5, 0.25, 0.125):
        if np.allclose(after, np.clip(before + a * step, *INPUT_BOUNDS), rtol=0, atol=1e-15):
            return a
    raise AssertionError(f"{after} is no halving of the step {step} from {before}")


# --- Iterations ---------------------------------------------------------------------------


@pytest.mark.parametrize("iterations", [1, 2, 4])
def test_rti_iterations_qps_each_lowering_the_true_cost(iterations, controllers, monkeypatch):
    """Rti.iterations QPs, each at the plan the previous one accepted, each accepted step a
    halving of its QP step that lowers the true cost (the problem's cost of eq. 15 at the
    plans, on a fresh problem); the result's cost is the true cost of its plan, and the
    rollouts are one per QP's linearisation and one per line-search trial, nothing more."""
    controller = controllers(iterations)
    calls = _spy_qp_steps(controller.backend, monkeypatch)
    problem = controller.problem_at(X_REST, STEP_UP)
    result = controller.backend.iterate(problem, np.zeros(NC))
    assert result.success and result.status == "kSolutionFound"
    assert result.iterations == iterations == len(calls)
    np.testing.assert_array_equal(calls[0][0], np.zeros(NC))
    plans = [plan for plan, _ in calls] + [result.plan]
    fresh = controller.problem_at(X_REST, STEP_UP)
    costs = [fresh.cost(plan) for plan in plans]
    assert all(np.diff(costs) < 0), costs
    assert result.cost == pytest.approx(costs[-1], rel=1e-12)
    trials = [1 + round(math.log2(1 / _accepted_fraction(plans[i], plans[i + 1], step)))
              for i, (_, step) in enumerate(calls)]
    assert problem.rollouts == 1 + sum(trials)


def test_iterations_stop_after_the_first_step_below_the_tolerance(controllers, monkeypatch):
    """Up to 10 iterations: they go on while the QP's step moves an input by at least
    Rti.step_tolerance and stop after the first that does not (before the 10)."""
    controller = controllers(10)
    calls = _spy_qp_steps(controller.backend, monkeypatch)
    result = controller.backend.iterate(controller.problem_at(X_REST, STEP_UP), np.zeros(NC))
    sizes = [np.max(np.abs(step)) for _, step in calls]
    assert result.success and result.iterations == len(calls) < 10
    assert all(size >= TOLERANCE for size in sizes[:-1]) and sizes[-1] < TOLERANCE, sizes


def test_a_start_at_the_optimum_stops_after_one_iteration(controllers, small_optimum,
                                                          monkeypatch):
    controller = controllers(5)
    calls = _spy_qp_steps(controller.backend, monkeypatch)
    result = controller.backend.iterate(controller.problem_at(X_REST, SMALL), small_optimum)
    assert result.success and result.iterations == 1 == len(calls)
    np.testing.assert_allclose(result.plan, small_optimum, rtol=0, atol=1e-9)
    assert result.cost == pytest.approx(controller.problem_at(X_REST, SMALL).cost(
        small_optimum), rel=1e-9)


def test_no_second_iteration_when_the_deadline_leaves_no_time_for_it(controllers,
                                                                     monkeypatch):
    """Rollouts of >= R: the first iteration (a rollout for the QP, one for the
    accepted full step) takes >= 2R; a deadline 5.5 R (+ the reserve) after the start leaves
    it the time (the candidate's rollout needs 2R left after the first) but leaves < 4R,
    twice the first iteration, for the second: iterate stops after one, with no deadline
    exception. Without the deadline the same problem takes all 3 iterations."""
    controller = controllers(3)
    unbounded = controller.backend.iterate(controller.problem_at(X_REST, STEP_UP),
                                           np.zeros(NC))
    assert unbounded.iterations == 3
    _slow_rollouts(controller, monkeypatch)
    calls = _spy_qp_steps(controller.backend, monkeypatch)
    problem = controller.problem_at(X_REST, STEP_UP, deadline=time.perf_counter()
                                    + DEADLINE_RESERVE_S + 5.5 * SLOW_ROLLOUT_S)
    result = controller.backend.iterate(problem, np.zeros(NC))
    assert result.success and result.iterations == 1 == len(calls)
    assert problem.rollouts == 2 and not problem.deadline_reached
    fresh = controller.problem_at(X_REST, STEP_UP)
    assert fresh.cost(result.plan) < fresh.cost(np.zeros(NC))


# --- QP failures --------------------------------------------------------------------------


def _nan_state():
    x0 = X_REST.copy()
    x0[2] = math.nan  # p_a: every predicted angle is NaN
    return x0


def test_a_non_finite_linearisation_fails_the_solve_with_the_plan_unchanged(controllers):
    controller = controllers(3)
    start = np.array([0.1, -0.2, 0.3, 0.0, 0.5])
    problem = controller.problem_at(_nan_state(), SMALL)
    step, status, predicted = controller.backend.qp_step(problem, start)
    assert step is None and status == QP_FAILED and math.isnan(predicted)
    result = controller.backend.iterate(problem, start)
    assert not result.success and result.status == QP_FAILED and result.iterations == 0
    np.testing.assert_array_equal(result.plan, start)
    assert math.isnan(result.cost)


@pytest.mark.parametrize("bad", ["theta", "sens", "gradient", "hessian"])
def test_any_non_finite_entry_of_a_hand_built_linearisation_fails_the_qp(bad, controllers):
    """_solve_qp on the real linearisation at SMALL_START with one entry of one part NaN
    (the finite one solves)."""
    controller = controllers()
    problem = controller.problem_at(X_REST, SMALL)
    theta, sens = problem.trajectory(SMALL_START)
    cost, gradient = problem.cost_and_gradient(SMALL_START)
    parts = {"theta": theta.copy(), "sens": sens.copy(), "gradient": gradient.copy(),
             "hessian": problem.gauss_newton_hessian(SMALL_START)}
    step, status, _ = controller.backend._solve_qp(SMALL_START, parts["theta"], parts["sens"],
                                                   cost, parts["gradient"], parts["hessian"])
    assert status == "kSolutionFound" and np.all(np.isfinite(step))
    parts[bad].flat[1] = math.nan
    step, status, predicted = controller.backend._solve_qp(
        SMALL_START, parts["theta"], parts["sens"], cost, parts["gradient"], parts["hessian"])
    assert step is None and status == QP_FAILED and math.isnan(predicted)


def _assert_range_unreachable(problem, plan):
    """By hand: even the box's most raising step leaves theta_1 below the range (theta_1 +
    max over the box of S_1 du < lo), so the linearised range has no solution in the box."""
    theta, sens = problem.trajectory(plan)
    reach = np.sum(np.maximum(sens[0] * (INPUT_BOUNDS[1] - plan),
                              sens[0] * (INPUT_BOUNDS[0] - plan)))
    assert theta[0] + reach < UNREACHABLE_RANGE[0]


@pytest.mark.parametrize("qp_solver", ["osqp", "clarabel"])
def test_a_qp_the_solver_finds_infeasible_fails_the_solve_with_the_plan_unchanged(
        qp_solver, controllers):
    controller = controllers(3, UNREACHABLE_RANGE, qp_solver)
    start = np.array([0.1, -0.2, 0.3, 0.0, 0.5])
    _assert_range_unreachable(controller.problem_at(X_REST, SMALL), start)
    result = controller.backend.iterate(controller.problem_at(X_REST, SMALL), start)
    assert not result.success and result.status == "kInfeasibleConstraints"
    assert result.iterations == 0
    np.testing.assert_array_equal(result.plan, start)


def test_a_later_qp_failure_ends_the_iterations_and_keeps_the_earlier_plan(controllers,
                                                                          monkeypatch):
    """The second of up to 4 QPs fails: the solve ends there, successful, with the first
    iteration's plan (the one the failed QP was at: cheaper than the start) and status."""
    controller = controllers(4)
    calls = _spy_qp_steps(controller.backend, monkeypatch, fail_from=1)
    result = controller.backend.iterate(controller.problem_at(X_REST, STEP_UP), np.zeros(NC))
    assert len(calls) == 2 and calls[1][1] is None
    assert result.success and result.status == "kSolutionFound" and result.iterations == 1
    np.testing.assert_array_equal(result.plan, calls[1][0])
    fresh = controller.problem_at(X_REST, STEP_UP)
    assert fresh.cost(result.plan) < fresh.cost(np.zeros(NC))
    assert result.cost == pytest.approx(fresh.cost(result.plan), rel=1e-12)


# --- The line search ----------------------------------------------------------------------


def test_a_line_search_no_halving_of_which_lowers_the_cost_returns_the_plan_and_its_cost(
        controllers, small_optimum):
    """From the optimum every step raises the cost (checked for each of the four trials):
    the plan itself is returned with its true cost, after all four trials."""
    controller = controllers()
    step = np.array([0.2, -0.1, 0.15, 0.05, -0.2])
    fresh = controller.problem_at(X_REST, SMALL)
    current = fresh.cost(small_optimum)
    assert all(fresh.cost(small_optimum + a * step) > current for a in (1, 0.5, 0.25, 0.125))
    problem = controller.problem_at(X_REST, SMALL)
    plan, cost = controller.backend._line_search(problem, small_optimum, step)
    np.testing.assert_array_equal(plan, small_optimum)
    assert cost == pytest.approx(current, rel=1e-12)
    assert problem.rollouts == 5  # the plan and the four trials


def test_a_line_search_along_an_ascent_direction_returns_the_plan(controllers):
    """Along +gradient from SMALL_START (cost rising at every trial, checked) nothing is
    accepted."""
    controller = controllers()
    fresh = controller.problem_at(X_REST, SMALL)
    current, gradient = fresh.cost_and_gradient(SMALL_START)
    step = 0.1 * gradient / np.max(np.abs(gradient))
    assert all(fresh.cost(SMALL_START + a * step) > current for a in (1, 0.5, 0.25, 0.125))
    plan, cost = controller.backend._line_search(controller.problem_at(X_REST, SMALL),
                                                 SMALL_START, step)
    np.testing.assert_array_equal(plan, SMALL_START)
    assert cost == pytest.approx(current, rel=1e-12)


def test_the_line_search_takes_the_first_halving_that_lowers_the_cost(controllers,
                                                                     small_optimum):
    """From u* + d along -3 d: the full step (to u* - 2 d) costs more than the start, the
    half (to u* - d / 2) less: that half step is taken, with its true cost."""
    controller = controllers()
    d = np.array([0.03, -0.02, 0.04, 0.01, -0.03])
    start, step = small_optimum + d, -3.0 * d
    fresh = controller.problem_at(X_REST, SMALL)
    assert fresh.cost(start + step) > fresh.cost(start) > fresh.cost(start + 0.5 * step)
    problem = controller.problem_at(X_REST, SMALL)
    plan, cost = controller.backend._line_search(problem, start, step)
    np.testing.assert_array_equal(plan, np.clip(start + 0.5 * step, *INPUT_BOUNDS))
    assert cost == pytest.approx(fresh.cost(start + 0.5 * step), rel=1e-12)
    assert problem.rollouts == 3


def test_the_line_search_refuses_a_cheaper_step_that_leaves_the_joint_range(controllers):
    """A joint range ending at 0.08 rad, a reference at 0.2: the full raise u = -1 is
    cheaper but its predicted angle passes 0.08; the half step is cheaper and inside."""
    controller = controllers(1, (JOINT_RANGE[0], 0.08))
    reference = np.full(NP, 0.2)
    fresh = controller.problem_at(X_REST, reference)
    full, half = -np.ones(NC), -0.5 * np.ones(NC)
    assert fresh.cost(full) < fresh.cost(np.zeros(NC)) and np.max(fresh.trajectory(full)[0]) > 0.08
    assert fresh.cost(half) < fresh.cost(np.zeros(NC)) and np.max(fresh.trajectory(half)[0]) < 0.08
    plan, cost = controller.backend._line_search(controller.problem_at(X_REST, reference),
                                                 np.zeros(NC), full)
    np.testing.assert_array_equal(plan, half)
    assert cost == pytest.approx(fresh.cost(half), rel=1e-12)


# --- The preparation and feedback phases --------------------------------------------------


def _assert_linearised_at(prepared, controller, x0, reference, plan):
    """Every field of a preparation against a fresh problem's rollout at `plan`."""
    fresh = controller.problem_at(x0, reference, state_sensitivity=True)
    theta, sens = fresh.trajectory(plan)
    np.testing.assert_array_equal(prepared.x0, x0)
    np.testing.assert_array_equal(prepared.plan, plan)
    np.testing.assert_allclose(prepared.theta, theta, rtol=1e-12)
    np.testing.assert_allclose(prepared.input_sensitivity, sens, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(prepared.state_sensitivity, fresh.theta_state_sensitivity(plan),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(prepared.gradient, fresh.cost_and_gradient(plan)[1],
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(prepared.hessian, fresh.gauss_newton_hessian(plan),
                               rtol=1e-12)
    np.testing.assert_allclose(prepared.hessian_inverse @ prepared.hessian, np.eye(NC),
                               atol=1e-9)


def test_prepare_linearises_at_its_iterations_plan(controllers):
    controller = controllers(2)
    problem = controller.problem_at(X_REST, SMALL, state_sensitivity=True)
    prepared = controller.backend.prepare(problem, SMALL_START)
    fresh = controller.problem_at(X_REST, SMALL)
    assert fresh.cost(prepared.plan) < fresh.cost(SMALL_START)  # the iterations moved it
    _assert_linearised_at(prepared, controller, X_REST, SMALL, prepared.plan)


def test_a_second_iteration_is_the_gauss_newton_step_by_hand_at_the_first_ones_plan(
        controllers, monkeypatch):
    """The preparation's iterations are SQP (Gauss-Newton) steps: with no bound active, the
    second one's step is -H^-1 g with H = 2 S^T W S + 2 R D^T D + floor I and
    g = 2 S^T W (theta - ref) + 2 R D^T D u, all at the first iteration's plan and computed
    here with numpy from a fresh problem's rollout (not from the backend's QP)."""
    controller = controllers(2)
    calls = _spy_qp_steps(controller.backend, monkeypatch)
    problem = controller.problem_at(X_REST, SMALL, state_sensitivity=True)
    controller.backend.prepare(problem, SMALL_START)
    assert len(calls) == 2
    plan = calls[1][0]
    theta, s = controller.problem_at(X_REST, SMALL).trajectory(plan)
    ocp = controller.ocp
    w, r, d = ocp.error_weights, ocp.input_weight, ocp.difference
    hessian = (2.0 * s.T @ (w[:, None] * s) + 2.0 * r * d.T @ d
               + ocp.hessian_floor * np.eye(NC))
    gradient = 2.0 * s.T @ (w * (theta - SMALL)) + 2.0 * r * d.T @ (d @ plan)
    expected = -np.linalg.solve(hessian, gradient)
    assert np.all(np.abs(plan + expected) < 0.9)  # the box is not active
    assert np.max(np.abs(expected)) > 10 * TOLERANCE  # a step a wrong term would change
    np.testing.assert_allclose(calls[1][1], expected, rtol=1e-4,
                               atol=1e-5 * np.max(np.abs(expected)))


def test_prepare_linearises_at_the_clipped_start_when_its_qp_fails(controllers):
    controller = controllers(2, UNREACHABLE_RANGE)
    start = np.array([1.4, -0.3, 0.2, -1.7, 0.0])
    clipped = np.clip(start, *INPUT_BOUNDS)
    _assert_range_unreachable(controller.problem_at(X_REST, SMALL), clipped)
    prepared = controller.backend.prepare(
        controller.problem_at(X_REST, SMALL, state_sensitivity=True), start)
    _assert_linearised_at(prepared, controller, X_REST, SMALL, clipped)


def test_prepare_of_a_non_finite_problem_prepares_nothing(controllers):
    controller = controllers(2)
    problem = controller.problem_at(_nan_state(), SMALL, state_sensitivity=True)
    assert controller.backend.prepare(problem, SMALL_START) is None


def test_prepare_returns_none_when_its_deadline_is_reached(controllers, monkeypatch):
    """A deadline already past: no rollout, nothing prepared. A deadline 2.5 R after the
    start with rollouts of R' >= R: the first rollout runs, the line search's next one would
    end past the deadline (< 1.5 R left, twice the first rollout's R' needed: the problem
    raises), and the preparation returns None, not the exception."""
    controller = controllers(2)
    past = controller.problem_at(X_REST, SMALL, deadline=time.perf_counter(),
                                 state_sensitivity=True)
    assert controller.backend.prepare(past, SMALL_START) is None
    assert past.rollouts == 0 and past.deadline_reached
    _slow_rollouts(controller, monkeypatch)
    problem = controller.problem_at(X_REST, SMALL, deadline=time.perf_counter()
                                    + DEADLINE_RESERVE_S + 2.5 * SLOW_ROLLOUT_S,
                                    state_sensitivity=True)
    assert controller.backend.prepare(problem, SMALL_START) is None
    assert problem.rollouts == 1 and problem.deadline_reached


def test_feedback_on_a_non_finite_preparation_keeps_the_prepared_plan(controllers):
    controller = controllers()
    prepared = controller.backend.prepare(
        controller.problem_at(X_REST, SMALL, state_sensitivity=True), SMALL_START)
    theta = prepared.theta.copy()
    theta[3] = math.nan
    result = controller.backend.feedback(controller.problem_at(X_REST, SMALL),
                                         dataclasses.replace(prepared, theta=theta))
    assert not result.success and result.status == QP_FAILED and result.iterations == 0
    np.testing.assert_array_equal(result.plan, prepared.plan)


def test_feedback_on_an_infeasible_qp_keeps_the_prepared_plan(controllers):
    controller = controllers(1, UNREACHABLE_RANGE)
    prepared = controller.backend.prepare(
        controller.problem_at(X_REST, SMALL, state_sensitivity=True), SMALL_START)
    _assert_range_unreachable(controller.problem_at(X_REST, SMALL), prepared.plan)
    result = controller.backend.feedback(controller.problem_at(X_REST, SMALL), prepared)
    assert not result.success and result.status == "kInfeasibleConstraints"
    np.testing.assert_array_equal(result.plan, prepared.plan)


# --- The QP's unconstrained shortcut ------------------------------------------------------


def _osqp_step(hessian, gradient, plan, theta, sens, joint_range):
    """The same QP solved by OSQP through a MathematicalProgram built here."""
    from pydrake.solvers import MathematicalProgram, OsqpSolver, SolverOptions

    prog = MathematicalProgram()
    du = prog.NewContinuousVariables(NC, "du")
    prog.AddQuadraticCost(hessian, gradient, du, is_convex=True)
    prog.AddBoundingBoxConstraint(INPUT_BOUNDS[0] - plan, INPUT_BOUNDS[1] - plan, du)
    prog.AddLinearConstraint(sens, joint_range[0] - theta, joint_range[1] - theta, du)
    options = SolverOptions()
    for name, value in (("eps_abs", 1e-10), ("eps_rel", 1e-10), ("polishing", 1)):
        options.SetOption(OsqpSolver.id(), name, value)
    result = OsqpSolver().Solve(prog, None, options)
    assert result.is_success()
    return result.GetSolution(du)


def _random_qp(seed, gradient_scale):
    rng = np.random.default_rng(seed)
    sens = 0.01 * rng.normal(size=(NP, NC))
    hessian = 2.0 * sens.T @ sens + 1e-3 * np.eye(NC)
    plan = rng.uniform(-0.5, 0.5, NC)
    theta = np.full(NP, 0.05) + 1e-3 * rng.normal(size=NP)
    return hessian, gradient_scale * rng.normal(size=NC), plan, theta, sens


@pytest.mark.parametrize("seed", range(5))
def test_the_unconstrained_step_is_osqps_solution_where_no_bound_binds(seed):
    """A small gradient: OSQP's solution (tight tolerances) keeps every bound inactive, and the
    shortcut returns it (to OSQP's tolerance)."""
    from dozer_drake.control.rti_backend import unconstrained_step

    hessian, gradient, plan, theta, sens = _random_qp(seed, 1e-5)
    expected = _osqp_step(hessian, gradient, plan, theta, sens, JOINT_RANGE)
    step = unconstrained_step(hessian, gradient, plan, theta, sens, INPUT_BOUNDS, JOINT_RANGE)
    assert step is not None
    np.testing.assert_allclose(step, expected, atol=1e-7)


@pytest.mark.parametrize("seed", range(5))
def test_the_unconstrained_step_declines_where_a_bound_binds(seed):
    """A large gradient drives the unconstrained minimiser out of the box: the shortcut
    declines (None) and OSQP's solution lies on a bound."""
    from dozer_drake.control.rti_backend import unconstrained_step

    hessian, gradient, plan, theta, sens = _random_qp(seed, 1.0)
    assert unconstrained_step(hessian, gradient, plan, theta, sens, INPUT_BOUNDS,
                              JOINT_RANGE) is None
    expected = _osqp_step(hessian, gradient, plan, theta, sens, JOINT_RANGE)
    assert np.isclose(np.abs(plan + expected), 1.0, atol=1e-6).any()


@pytest.mark.parametrize("bad", ["hessian", "gradient", "theta", "sens"])
def test_the_unconstrained_step_declines_a_non_finite_part(bad):
    from dozer_drake.control.rti_backend import unconstrained_step

    parts = dict(zip(("hessian", "gradient", "plan", "theta", "sens"), _random_qp(0, 1e-5)))
    parts[bad].flat[0] = math.nan
    assert unconstrained_step(*parts.values(), INPUT_BOUNDS, JOINT_RANGE) is None


def test_the_backends_qp_step_equals_osqps_on_a_real_linearisation(controllers):
    """The backend's QP on a real linearisation (no bound active): its step equals OSQP's on
    the same QP, and the cost it reports is the QP model's at that step."""
    controller = controllers()
    problem = controller.problem_at(X_REST, SMALL)
    theta, sens = problem.trajectory(SMALL_START)
    cost, gradient = problem.cost_and_gradient(SMALL_START)
    hessian = problem.gauss_newton_hessian(SMALL_START)
    step, status, predicted = controller.backend._solve_qp(SMALL_START, theta, sens, cost,
                                                           gradient, hessian)
    expected = _osqp_step(hessian, gradient, SMALL_START, theta, sens, JOINT_RANGE)
    np.testing.assert_allclose(step, expected, atol=1e-7)
    # The QP's model cost at the step, by hand.
    assert predicted == pytest.approx(cost + gradient @ step + 0.5 * step @ hessian @ step,
                                      rel=1e-12)


def test_the_feedback_with_the_prepared_inverse_is_osqps_step_of_its_qp(controllers):
    """The feedback at a measured state off the predicted one: its plan is the prepared plan
    plus OSQP's solution of the QP built here from the prepared linearisation (theta corrected
    to first order, the gradient less the prepared one), not from the backend."""
    controller = controllers()
    prepared = controller.backend.prepare(
        controller.problem_at(X_REST, SMALL, state_sensitivity=True), SMALL_START)
    x0 = X_REST + np.array([2e-4, 1e-3, 0.05, -0.05, 0.0, 0.0])
    problem = controller.problem_at(x0, SMALL)
    result = controller.backend.feedback(problem, prepared)
    theta = prepared.theta + prepared.state_sensitivity @ (x0 - prepared.x0)
    _, gradient = problem.cost_and_gradient_of(theta, prepared.input_sensitivity,
                                               prepared.plan)
    expected = _osqp_step(prepared.hessian, gradient - prepared.gradient, prepared.plan, theta,
                          prepared.input_sensitivity, JOINT_RANGE)
    assert result.success and np.max(np.abs(expected)) > 1e-4  # the measurement moved it
    np.testing.assert_allclose(result.plan, prepared.plan + expected, atol=1e-7)
