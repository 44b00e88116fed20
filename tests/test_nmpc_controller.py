"""NmpcController and its OCP (paper Sec. III, eqs. 13-15): the cost against eq. (15) by
hand and its gradient against finite differences, a closed loop on the prediction model, input
bounds and the joint-range constraint, failure handling, and the periodic zero-order hold."""

import dataclasses
import math

import numpy as np
import pytest
from known_limits import stroke_end_stall
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from nmpc_states import holding_state_pa, to_measured, to_model

from dozer_drake.control.records import SolveLog, SolveRecord
from dozer_drake.model import kinematics, physics
from dozer_drake.systems.nmpc import NmpcController
from dozer_drake.parameters import MachineParams
from dozer_drake.loading import load_scenario
from dozer_drake.model.prediction import ModelSmoothing, PredictionModel
from dozer_drake.nmpc_settings import Ipopt, Nmpc, Snopt, TimingSettings
from dozer_drake.simulation import simulate

P = MachineParams()
SETTINGS = Nmpc(timing=TimingSettings(deadline_ms=math.inf))
"""No deadline: these tests check what the solver finds, which a wall-clock deadline would
make depend on the machine's load (tests/test_deadline_and_rti.py tests the deadline)."""
TS = SETTINGS.timing.sample_time_s
NP, NC = SETTINGS.problem.prediction_horizon, SETTINGS.problem.control_horizon
JOINT_RANGE = physics.joint_range(P.arm, P.cylinder)


@pytest.fixture(scope="module")
def controller():
    return NmpcController(P, SETTINGS, JOINT_RANGE)


def _with(part: str, **fields) -> Nmpc:
    """SETTINGS with these fields of one of its parts (problem, model, timing, solver)."""
    return dataclasses.replace(SETTINGS, **{part: dataclasses.replace(getattr(SETTINGS, part),
                                                                      **fields)})


def _independent_model(settings=SETTINGS):
    """A prediction model built here with the controller's settings (not the controller's own)."""
    model = settings.model
    return PredictionModel(P, settings.timing.sample_time_s, model.substeps,
                           ModelSmoothing(model.friction_smoothing_m_s, model.opening_smoothing))




RNG = np.random.default_rng(7)
_MOVING = np.array([0.0346, -0.0301, 0.396, 3.794, 0.4, 0.0])  # lowering, MPa units
PROBLEMS = [
    ("rest, ramp reference", to_model(holding_state_pa(0.05)),
     np.linspace(0.052, 0.07, NP), RNG.uniform(-1.0, 1.0, NC)),
    ("rest, deadband inputs", to_model(holding_state_pa(-0.05, 2.0e6)),
     np.full(NP, -0.06), RNG.uniform(-0.1, 0.1, NC)),
    ("lowering, random inputs", _MOVING, np.linspace(0.03, 0.0, NP),
     RNG.uniform(-1.0, 1.0, NC)),
]


def _eq_15_by_hand(settings, x0, reference, inputs):
    """J_R of eq. (15) from a rollout: Q 2^(k-1) for k = 1..Np-1, W at Np, R on u_{n-1} - u_n
    for n = 1..Nc (u_Nc = u_{Nc-1}, held), all times cost_scale."""
    problem = settings.problem
    theta = _independent_model(settings).rollout(x0, inputs, problem.prediction_horizon)[:, 0]
    total = 0.0
    for k in range(1, problem.prediction_horizon):
        total += problem.q_weight * 2.0 ** (k - 1) * (reference[k - 1] - theta[k - 1]) ** 2
    total += problem.w_weight * (reference[-1] - theta[-1]) ** 2
    held = list(inputs) + [inputs[-1]]
    for n in range(1, problem.control_horizon + 1):
        total += problem.r_weight * (held[n - 1] - held[n]) ** 2
    return problem.cost_scale * total


@pytest.mark.parametrize("name, x0, reference, inputs", PROBLEMS, ids=[p[0] for p in PROBLEMS])
def test_cost_is_eq_15(name, x0, reference, inputs):
    # Weights set apart from each other (and R large enough to matter) so that a swapped or
    # misplaced weight shows.
    settings = _with("problem", q_weight=7.0, w_weight=93.0, r_weight=0.37, cost_scale=25.0)
    problem = NmpcController(P, settings, JOINT_RANGE).problem_at(x0, reference)
    expected = _eq_15_by_hand(settings, x0, reference, inputs)
    # The controller's model may be the compiled backend: same operations, rounding apart.
    assert problem.cost(inputs) == pytest.approx(expected, rel=1e-10)
    assert problem.cost_and_gradient(inputs)[0] == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("name, x0, reference, inputs", PROBLEMS, ids=[p[0] for p in PROBLEMS])
def test_cost_gradient_equals_finite_differences(controller, name, x0, reference, inputs):
    problem = controller.problem_at(x0, reference)
    cost, gradient = problem.cost_and_gradient(inputs)
    assert gradient.shape == (NC,)

    def central(h):
        out = np.zeros(NC)
        for j in range(NC):
            e = np.zeros(NC)
            e[j] = h
            out[j] = (problem.cost(inputs + e) - problem.cost(inputs - e)) / (2 * h)
        return out

    h = 2e-5
    expected = (4.0 * central(h / 2) - central(h)) / 3.0  # Richardson: truncation O(h^4)
    assert np.max(np.abs(gradient - expected)) <= 1e-6 * np.max(np.abs(expected))
    # The cached value at the evaluated inputs is still the cost there (no stale cache).
    assert problem.cost(inputs) == cost


def test_closed_loop_on_the_prediction_model_converges(controller):
    """The prediction model as the plant (no mismatch), a constant reference 0.02 rad above the
    start: the error must fall below 1e-4 rad (0.34 mm at the edge) within 1 s and stay there
    for the next second. The model's deadband has a small slope (rounded corners), so no
    deadband limit cycle or offset is expected beyond the solver's tolerance."""
    plant = _independent_model()
    theta0 = 0.05
    x = to_model(holding_state_pa(theta0))
    reference = np.full(NP, theta0 + 0.02)
    plan = np.zeros(NC)
    errors, commands = [], []
    for k in range(50):
        plan, record = controller.solve(k * TS, to_measured(x), reference, 0.0, plan)
        assert record.success and not record.fallback, record
        assert record.command == plan[0]
        commands.append(plan[0])
        x = plant.step(x, plan[0])
        errors.append(reference[0] - x[0])
    errors, commands = np.abs(errors), np.array(commands)
    assert np.all(errors[24:] < 1e-4)  # from 1 s on
    assert errors[-1] < 0.01 * errors[0]  # more than 99 % of the step removed
    assert errors[-1] <= errors[24]  # and still converging, no limit cycle
    assert np.all(np.abs(commands) <= 1.0)
    assert commands[0] == pytest.approx(-1.0, abs=1e-6)  # raising a 0.02 rad error saturates
    # The spool holds still inside the plant valve's deadband (where the real valve is closed):
    # the model's rounded deadband asks for a small holding command against its own leak.
    deadband = min(t.deadband() for t in (P.valve.table_pa, P.valve.table_pb, P.valve.table_at,
                                          P.valve.table_bt))
    assert abs(x[4]) < deadband and abs(x[5]) < 0.05


@pytest.mark.parametrize("offset, saturated", [(0.1, -1.0), (-0.1, 1.0)])
def test_plan_respects_the_input_bounds(controller, offset, saturated):
    """A 0.1 rad step reference asks for more than full valve opening: the plan saturates at the
    bound (u < 0 raises the blade) and never beyond it."""
    theta0 = 0.05
    state = holding_state_pa(theta0)
    plan, record = controller.solve(0.0, state, np.full(NP, theta0 + offset), 0.0, np.zeros(NC))
    assert record.success
    assert np.all(np.abs(plan) <= 1.0)
    assert plan[0] == pytest.approx(saturated, abs=1e-6)
    # KKT at the bound: the cost still falls outwards, so the bound (not the cost) stops u_0.
    problem = controller.problem_at(to_model(state), np.full(NP, theta0 + offset))
    _, gradient = problem.cost_and_gradient(plan)
    assert gradient[0] * saturated < 0  # pushing further would lower the cost: the bound binds


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow of the diverging rollouts
@stroke_end_stall
def test_joint_range_constraint_near_the_stroke_end(controller):
    """From 0.01 rad below full retraction with a reference beyond it, the plan must raise the
    blade towards the limit without predicting it past the limit."""
    lo, hi = JOINT_RANGE
    state = holding_state_pa(hi - 0.01)
    plan, record = controller.solve(0.0, state, np.full(NP, hi + 0.1), 0.0, np.zeros(NC))
    assert record.success
    theta = _independent_model().rollout(to_model(state), plan, NP)[:, 0]
    assert np.max(theta) <= hi + 1e-5
    assert theta[-1] > hi - 0.005  # it did move towards the limit


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow of the diverging rollouts
@pytest.mark.parametrize("solver", [Snopt(), Ipopt()], ids=["snopt", "ipopt"])
def test_solve_whose_warm_start_diverges_in_the_end_stop_applies_the_shifted_plan(solver):
    """The known limit above from a raising warm start: 0.01 rad short of full retraction the
    shifted previous plan drives the piston into the stop, where the controller's rollout of it
    diverges. The solve still returns (no exception leaves it), applies the shifted plan and
    records a fallback: no NaN reaches the command."""
    controller = NmpcController(P, dataclasses.replace(SETTINGS, solver=solver), JOINT_RANGE)
    hi = JOINT_RANGE[1]
    state, previous = holding_state_pa(hi - 0.01), np.array([-0.3, -0.5, -0.6, -0.7, -0.8])
    shifted = np.array([-0.5, -0.6, -0.7, -0.8, -0.8])  # u_1..u_4, u_4 held
    # The case this is about: the model's rollout of the warm start diverges, to a NaN or far
    # out of the joint's range on either side (at 100 substeps it rests on the stop within
    # 1e-3 rad, test_prediction.py; with the exponential step it rebounds to tens of rad).
    theta = _independent_model().rollout(to_model(state), shifted, NP)[:, 0]
    lo = JOINT_RANGE[0]
    assert not (np.all(np.isfinite(theta)) and np.all((lo - 0.01 < theta) & (theta < hi + 0.01)))
    plan, record = controller.solve(0.0, state, np.full(NP, hi + 0.1), 0.0, previous)
    assert record.fallback and not record.success, record
    np.testing.assert_array_equal(plan, shifted)
    assert record.command == -0.5


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow of the diverging rollouts
def test_closed_loop_into_the_stroke_end_keeps_the_blade_safe():
    """The plant (MultibodyPlant, hydraulics, valve) and the NMPC, the reference rising to
    0.5 mm below the highest edge elevation the stroke allows (a reference the scenario
    accepts): the blade runs into the full-retraction stop, where the solves' rollouts diverge
    and they fall back (and the controller centres once too many fail in a row). The run goes
    on, the command stays finite in [-1, 1], the piston inside the stroke up to the stop's
    deflection, and the pressures between the make-up valve's and the relief valve's limits."""
    arm, cyl = P.arm, P.cylinder
    hi = JOINT_RANGE[1]
    top = kinematics.edge_in_world(arm, [0.0, 0.0, 0.0], hi)[1] - 0.5e-3
    scenario = load_scenario("stationary", overrides={
        "duration_s": 1.2, "reference.at": [0.0, 0.2, 0.6],
        "reference.elevation_m": [1.05, 1.05, float(top)], "nmpc.timing.deadline_ms": math.inf})
    assert scenario.plant == P  # the bounds below are the default machine's
    result = simulate(scenario)
    logs, records = result.logs, result.solve_log.records
    assert logs["time"][-1] == pytest.approx(scenario.duration_s)
    assert any(r.fallback for r in records)  # the loop did reach the stop's divergence
    commands = logs["command"][:, 0]
    assert np.all(np.isfinite(commands)) and np.all(np.abs(commands) <= 1.0)
    # The stop's deflection: the largest force the oil and the blade's weight can put on the
    # piston (the relief pressure on the full piston area, the arm's whole weight through the
    # moment arm) over the stop's stiffness, doubled (a suddenly applied force overshoots to
    # twice its static deflection; the stop's damping only lowers that).
    weight = arm.mass_kg * physics.GRAVITY_M_S2 * arm.com_distance_m / (
        cyl.count * abs(physics.moment_arm(arm, hi)))
    deflection = 2.0 * (cyl.relief_pressure_pa * cyl.area_a_m2 + weight) / (
        cyl.end_stop_stiffness_n_m)
    piston = logs["piston"][:, 0]
    # Near full retraction (x = 0) the solves fail in a row: after
    # fault_handling.max_fallback_samples of them the controller centres the valve (its safe
    # state, logged), a few cm short of the stop.
    assert np.min(piston) < 0.05
    fault = logs["fault"]
    assert np.any((fault[:, 2] > 0) & (fault[:, 3] > scenario.fault_handling.max_fallback_samples))
    assert -deflection <= np.min(piston) and np.max(piston) <= cyl.stroke_m + deflection
    # A chamber falls below the return pressure only by the make-up valve's depression at its
    # flow, 0.5 MPa at the rated flow Q_N (the conductance's definition); it rises above the
    # relief setting only while the relief valve passes flow.
    depression = P.valve.rated_flow_m3_s / cyl.makeup_conductance_m3_s_pa
    pressures = logs["pressures"]
    assert np.all(pressures >= cyl.return_pressure_pa - depression)
    assert np.all(pressures <= cyl.relief_pressure_pa)


@pytest.mark.parametrize("upper_margin_rad, constrained", [(0.3, False), (0.004, True)])
def test_joint_range_constraint_when_needed_solves_as_always(upper_margin_rad, constrained):
    """"when_needed" solves without the joint-range constraint first and again with it only
    when that plan leaves the range. Far from the range (0.3 rad) the first plan stands; with
    the upper limit 0.004 rad above the blade and a reference 0.02 rad up, the first
    plan crosses it, the constrained program is solved, and the plan respects the limit. Both
    give the plan of "always", which has the constraint in every solve."""
    theta0 = 0.05
    joint_range = (JOINT_RANGE[0], theta0 + upper_margin_rad)
    state, reference = holding_state_pa(theta0), np.full(NP, theta0 + 0.02)
    plans = {}
    for mode in ("when_needed", "always"):
        settings = _with("problem", joint_range_constraint=mode)
        plans[mode], record = NmpcController(P, settings, joint_range).solve(
            0.0, state, reference, 0.0, np.zeros(NC))
        assert record.success
        assert record.joint_constrained == (constrained or mode == "always")
    np.testing.assert_allclose(plans["when_needed"], plans["always"], atol=1e-4)
    theta = _independent_model().rollout(to_model(state), plans["when_needed"], NP)[:, 0]
    assert np.max(theta) <= joint_range[1] + 1e-5
    if constrained:
        unconstrained = NmpcController(P, SETTINGS, (JOINT_RANGE[0], theta0 + 0.3)).solve(
            0.0, state, reference, 0.0, np.zeros(NC))[0]
        theta_free = _independent_model().rollout(to_model(state), unconstrained, NP)[:, 0]
        assert np.max(theta_free) > joint_range[1] + 1e-3  # the constraint was needed


class _CountingSolver:
    """Wraps a solver and counts its Solve calls."""

    def __init__(self, solver):
        self.solver, self.calls = solver, 0

    def Solve(self, *args):
        self.calls += 1
        return self.solver.Solve(*args)


@pytest.mark.parametrize("name, x0, reference, inputs", PROBLEMS[:2])
def test_preconditioner_refresh_keeps_the_solution(name, x0, reference, inputs):
    """Restarting SNOPT every 3 major iterations with the Gauss-Newton preconditioner
    recomputed at its iterate (more restarts than the default 15 makes) ends at the solution
    of the uninterrupted solve. (Not on the third problem: from its random warm start the
    uninterrupted solve stops at its iteration limit, and restarts change which of the
    non-convex problem's local minima is reached.)"""
    solutions, solves = [], []
    for refresh in (0, 3):
        settings = _with("solver", preconditioner_refresh_iterations=refresh)
        controller = NmpcController(P, settings, JOINT_RANGE)
        counting = _CountingSolver(controller.backend._solver)
        controller.backend._solver = counting
        plan, record = controller.solve(0.0, to_measured(x0), reference, 0.0, inputs)
        assert record.success, record.status
        solutions.append((plan, record.cost))
        solves.append(counting.calls)
    assert solves[0] == 1 and solves[1] > 1  # the restarts did happen
    (plan_0, cost_0), (plan_3, cost_3) = solutions
    assert cost_3 == pytest.approx(cost_0, rel=1e-6)
    np.testing.assert_allclose(plan_3, plan_0, atol=1e-3)


@pytest.mark.parametrize("name, x0, reference, inputs", PROBLEMS)
def test_gauss_newton_warm_start_lowers_the_cost_inside_the_box(name, x0, reference, inputs):
    """Each accepted step lowers the cost of eq. (15) and keeps u in [-1, 1]; no steps return
    the (clipped) plan itself; the first step is the Gauss-Newton step, clipped, when it
    lowers the cost."""
    problem = NmpcController(P, SETTINGS, JOINT_RANGE).problem_at(x0, reference)
    start = np.clip(inputs, -1.0, 1.0)
    np.testing.assert_array_equal(problem.gauss_newton_warm_start(inputs, 0), start)
    costs = [problem.cost(start)]
    for steps in (1, 2, 3):
        plan = problem.gauss_newton_warm_start(inputs, steps)
        assert np.all(np.abs(plan) <= 1.0)
        costs.append(problem.cost(plan))
    assert costs == sorted(costs, reverse=True)
    if name != "rest, deadband inputs":  # outside the deadband the steps do improve
        assert costs[3] < 0.1 * costs[0]
    cost, gradient = problem.cost_and_gradient(start)
    newton = np.clip(start - np.linalg.solve(problem.gauss_newton_hessian(start), gradient),
                     -1.0, 1.0)
    if problem.cost(newton) < cost:
        np.testing.assert_allclose(problem.gauss_newton_warm_start(inputs, 1), newton)
        assert costs[1] < costs[0]


def test_compiled_tracking_cost_equals_the_python_one_and_numpy_algebra():
    """The compiled twin runs the same loops as model.tracking_cost_and_gradient; both equal
    the cost and gradient written in matrix form, J = e^T W e + R |D u|^2 with e = ref -
    theta, dJ/du = -2 S^T W e + 2 R D^T D u."""
    from dozer_drake.model.compiled import compiled_tracking_cost
    from dozer_drake.model.tracking_cost import tracking_cost_and_gradient

    rng = np.random.default_rng(3)
    theta, reference = rng.normal(size=NP), rng.normal(size=NP)
    sens, inputs = rng.normal(size=(NP, NC)), rng.uniform(-1.0, 1.0, NC)
    weights, input_weight = rng.uniform(0.5, 2.0, NP), 0.3
    error = reference - theta
    moves = -np.diff(inputs)  # u_n - u_{n+1}
    expected_cost = weights @ error**2 + input_weight * moves @ moves
    d = np.eye(NC)[:-1] - np.eye(NC)[1:]
    expected_gradient = -2.0 * sens.T @ (weights * error) + 2.0 * input_weight * d.T @ d @ inputs
    for function in (tracking_cost_and_gradient, compiled_tracking_cost):
        gradient = np.empty(NC)
        cost = function(theta, sens, reference, inputs, weights, input_weight, gradient)
        assert cost == pytest.approx(expected_cost, rel=1e-13)
        np.testing.assert_allclose(gradient, expected_gradient, rtol=1e-12, atol=1e-13)


def test_numpy_backend_solves_like_the_compiled_one():
    """The reference backend (complex-step sensitivities, the cost in Python) reaches the
    compiled backend's plan from the same measurement."""
    theta0 = 0.05
    state, reference = holding_state_pa(theta0), np.linspace(theta0, theta0 - 0.01, NP)
    plans = []
    for backend in ("numba", "numpy"):
        settings = _with("model", backend=backend)
        plan, record = NmpcController(P, settings, JOINT_RANGE).solve(
            0.0, state, reference, 0.0, np.zeros(NC))
        assert record.success
        plans.append(plan)
    np.testing.assert_allclose(plans[1], plans[0], atol=1e-6)


def test_solve_record_counts_and_times_the_rollouts():
    """cost_evaluations is the number of prediction-model rollouts the solve ran, and model_ms
    their wall time, which lies inside the solve's own."""
    controller = NmpcController(P, SETTINGS, JOINT_RANGE)
    model, calls = controller.model, []
    rollout = model.rollout_with_sensitivity

    def counted(*args):
        calls.append(args)
        return rollout(*args)

    model.rollout_with_sensitivity = counted
    theta0 = 0.05
    _, record = controller.solve(0.0, holding_state_pa(theta0), np.full(NP, theta0 - 0.01),
                                 0.0, np.zeros(NC))
    assert record.success
    assert record.cost_evaluations == len(calls) > 1
    assert 0.0 < record.model_ms < record.wall_ms


# --- Failure handling ----------------------------------------------------------------------

PREVIOUS_PLAN = np.array([0.3, -0.2, 0.5, 1.4, -0.1])  # 1.4: the warm start is clipped to the box


def _shifted(plan):
    return np.clip(np.append(plan[1:], plan[-1]), -1.0, 1.0)


@pytest.mark.parametrize("what", ["state", "reference", "state inf"])
def test_non_finite_measurement_applies_the_shifted_previous_plan(controller, what):
    theta0 = 0.05
    state = holding_state_pa(theta0)
    reference = np.full(NP, theta0 + 0.01)
    if what == "state":
        state[2] = np.nan
    elif what == "reference":
        reference[4] = np.nan
    else:
        state[0] = np.inf
    plan, record = controller.solve(1.2, state, reference, 0.0, PREVIOUS_PLAN)
    np.testing.assert_array_equal(plan, [-0.2, 0.5, 1.0, -0.1, -0.1])
    np.testing.assert_array_equal(plan, _shifted(PREVIOUS_PLAN))
    assert record.fallback and not record.success
    assert record.time_s == 1.2
    assert record.command == -0.2 and math.isfinite(record.command)
    assert np.all(np.isfinite(plan))


def test_unconverged_solve_never_applies_a_worse_plan_than_the_shifted_one():
    """One SNOPT major iteration cannot converge a 0.05 rad step: the solve reports failure,
    and the plan applied is its iterate only if that is cheaper than the shifted previous plan
    (inexact), else the shifted plan itself (fallback)."""
    settings = _with("solver", max_iterations=1)
    controller = NmpcController(P, settings, JOINT_RANGE)
    theta0 = 0.05
    state, reference = holding_state_pa(theta0), np.full(NP, theta0 + 0.05)
    plan, record = controller.solve(0.0, state, reference, 0.0, PREVIOUS_PLAN)
    assert not record.success and record.inexact != record.fallback
    shifted = _shifted(PREVIOUS_PLAN)
    problem = controller.problem_at(to_model(state), reference)
    if record.fallback:
        np.testing.assert_array_equal(plan, shifted)
    else:
        assert problem.cost(plan) < problem.cost(shifted)


def test_leaf_system_update_with_nan_state_outputs_the_shifted_plan(controller):
    """Through the system's own periodic update: the new discrete state is [u_0; plan] of the
    shifted previous plan and a record of a fallback at the update's time; the record output
    says no solve before the first update."""
    context = controller.CreateDefaultContext()
    controller.GetInputPort("state").FixValue(context, np.full(6, np.nan))
    controller.GetInputPort("reference").FixValue(context, np.zeros(NP))
    controller.GetInputPort("tau_ext").FixValue(context, [0.0])
    context.get_mutable_discrete_state(1).SetFromVector(PREVIOUS_PLAN)
    context.SetTime(0.36)
    assert math.isnan(controller.GetOutputPort("solve_record").Eval(context)[0])
    update = controller.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_array_equal(update.get_vector(1).CopyToVector(), _shifted(PREVIOUS_PLAN))
    assert update.get_vector(0).GetAtIndex(0) == -0.2
    record = SolveRecord.from_vector(update.get_vector(2).CopyToVector())
    assert record.fallback and not record.success
    assert record.status == "non-finite measurement"
    assert record.time_s == 0.36 and record.command == -0.2


# --- The LeafSystem: periodic solve, zero-order hold ---------------------------------------


def _diagram(reference_system):
    builder = DiagramBuilder()
    controller = builder.AddSystem(NmpcController(P, SETTINGS, JOINT_RANGE))
    theta0 = 0.05
    state = builder.AddSystem(ConstantVectorSource(holding_state_pa(theta0)))
    tau_ext = builder.AddSystem(ConstantVectorSource([0.0]))
    reference = builder.AddSystem(reference_system)
    builder.Connect(state.get_output_port(), controller.GetInputPort("state"))
    builder.Connect(reference.get_output_port(), controller.GetInputPort("reference"))
    builder.Connect(tau_ext.get_output_port(), controller.GetInputPort("tau_ext"))
    logger = LogVectorOutput(controller.GetOutputPort("command"), builder, 0.005)
    records = LogVectorOutput(controller.GetOutputPort("solve_record"), builder, TS)
    return builder.Build(), controller, logger, records


def _records(controller, record_logger, context):
    """The solve records logged so far and the latest one, still in the controller's state."""
    latest = controller.GetOutputPort("solve_record").Eval(
        controller.GetMyContextFromRoot(context))
    return SolveLog.from_vector_log(record_logger.FindLog(context), latest).records


def _check_zero_order_hold(log, records):
    """Every logged command is the command of the latest solve strictly before the sample (a
    publish at t_k sees the value held since t_{k-1}; the update at t_k follows it), and the
    default 0 before the first solve."""
    times, values = log.sample_times(), log.data()[0]
    solve_times = np.array([r.time_s for r in records])
    for t, value in zip(times, values, strict=True):
        earlier = np.nonzero(solve_times < t - 1e-9)[0]
        expected = records[earlier[-1]].command if earlier.size else 0.0
        assert value == expected, (t, value, expected)


def test_solves_at_multiples_of_ts_with_a_zero_order_hold():
    theta0 = 0.05
    diagram, controller, logger, record_logger = _diagram(
        ConstantVectorSource(np.linspace(theta0 + 0.002, theta0 + 0.02, NP)))
    period, offset = (controller.GetUniquePeriodicDiscreteUpdateAttribute().period_sec(),
                      controller.GetUniquePeriodicDiscreteUpdateAttribute().offset_sec())
    assert (period, offset) == (TS, 0.0)
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.2)
    context = simulator.get_context()
    # Solves at 0, 0.04, ..., 0.16: the update due at exactly t = 0.2 = 5 Ts is not processed by
    # AdvanceTo(0.2), it is the first thing the next step does. The log at 0.2 holds the
    # record of the solve at 0.16.
    assert len(_records(controller, record_logger, context)) == 5
    assert len(SolveLog.from_vector_log(record_logger.FindLog(context))) == 5
    simulator.AdvanceTo(0.21)
    # The sixth solve (at 0.2) is in the controller's state; its log sample comes at 0.24.
    assert len(SolveLog.from_vector_log(record_logger.FindLog(context))) == 5
    records = _records(controller, record_logger, context)
    assert len(records) == 1 + math.floor(0.21 / TS) == 6
    np.testing.assert_allclose([r.time_s for r in records], TS * np.arange(6), rtol=0,
                               atol=1e-12)
    assert all(r.success for r in records)
    log = logger.FindLog(context)
    _check_zero_order_hold(log, records)
    # The output now holds the last solve's command.
    command = controller.GetOutputPort("command").Eval(
        controller.GetMyContextFromRoot(context))[0]
    assert command == records[-1].command


def test_zero_order_hold_with_a_moving_reference():
    """A reference rising at 0.01 rad/s makes every solve's command differ, so the hold shows:
    the logged command is piecewise constant with jumps only just after multiples of Ts."""
    theta0 = 0.05
    times = np.array([0.0, 1.0])
    values = np.vstack([theta0 + 2e-4 * np.arange(1, NP + 1) + 0.01 * times[i]
                        for i in range(2)]).T
    source = TrajectorySource(PiecewisePolynomial.FirstOrderHold(times, values))
    diagram, controller, logger, record_logger = _diagram(source)
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.21)
    records = _records(controller, record_logger, simulator.get_context())
    assert len(records) == 6
    commands = np.array([r.command for r in records])
    assert np.all(np.abs(np.diff(commands)) > 1e-6)  # the test can tell the solves apart
    log = logger.FindLog(simulator.get_context())
    _check_zero_order_hold(log, records)
    values = log.data()[0]
    jumps = log.sample_times()[1:][np.diff(values) != 0]
    # Every change shows at the first log sample after a solve time.
    np.testing.assert_allclose(jumps, TS * np.arange(len(jumps)) + 0.005, atol=1e-9)


def test_iteration_limited_solve_applies_an_improving_plan():
    """With SNOPT stopped after two major iterations, the plan it reached is applied when it
    is feasible and cheaper than the warm start (inexact), and otherwise the shifted plan."""
    settings = Nmpc(solver=Snopt(max_iterations=2), timing=TimingSettings(deadline_ms=math.inf))
    limited = NmpcController(P, settings, JOINT_RANGE)
    theta0 = 0.05
    state = holding_state_pa(theta0)
    reference = np.full(NP, theta0 - 0.02)  # blade down: needs a positive command
    plan, record = limited.solve(0.0, state, reference, 0.0, np.zeros(NC))
    assert record.status == "kIterationLimit" and not record.success
    assert record.inexact and not record.fallback
    problem = limited.problem_at(to_model(state), reference)
    assert problem.cost(plan) < problem.cost(np.zeros(NC))
    assert np.all(np.abs(plan) <= 1.0)
