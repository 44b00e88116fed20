"""The NMPC's deadline (nmpc.timing.deadline_ms), the computation delay in the simulation
(nmpc.timing.command_timing) and the real-time iteration backend (nmpc.solver: !Rti)."""

import math
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from nmpc_states import holding_state_pa, to_measured, to_model

from dozer_drake.control.ocp import (DEADLINE_RESERVE_S, delayed_reference,
                                     predicted_reference, shifted_plan)
from dozer_drake.control.records import DEADLINE, SolveLog
from dozer_drake.control.rti_backend import PreparedIteration
from dozer_drake.model import physics
from dozer_drake.model.prediction import ModelSmoothing, PredictionModel
from dozer_drake.nmpc_settings import Ipopt, Nmpc, Rti, Snopt, TimingSettings
from dozer_drake.parameters import MachineParams
from dozer_drake.systems.nmpc import NmpcController

P = MachineParams()
SETTINGS = Nmpc()
TS = SETTINGS.timing.sample_time_s
NP, NC = SETTINGS.problem.prediction_horizon, SETTINGS.problem.control_horizon
JOINT_RANGE = physics.joint_range(P.arm, P.cylinder)


def nmpc(solver=None, **timing) -> Nmpc:
    """The default NMPC with a solver variant (default Snopt) and these timing fields."""
    return Nmpc(solver=solver or Snopt(), timing=TimingSettings(**timing))


RTI = nmpc(Rti(), deadline_ms=math.inf)




def _independent_model():
    model = SETTINGS.model
    return PredictionModel(P, TS, model.substeps,
                           ModelSmoothing(model.friction_smoothing_m_s, model.opening_smoothing))


# --- Settings -----------------------------------------------------------------------------


def test_deadline_defaults_to_half_the_sample_time_and_bad_values_are_named():
    assert TimingSettings().deadline_s == pytest.approx(0.5 * TS)
    assert TimingSettings(deadline_ms=7.0).deadline_s == pytest.approx(7e-3)
    assert TimingSettings(deadline_ms=math.inf).deadline_s == math.inf
    with pytest.raises(ValueError, match=r"TimingSettings.deadline_ms.*\(0, 40\] ms"):
        TimingSettings(deadline_ms=41.0)
    with pytest.raises(ValueError, match="TimingSettings.command_timing"):
        TimingSettings(command_timing="later")
    with pytest.raises(ValueError, match="TimingSettings.command_release_period_ms.*divisor"):
        TimingSettings(command_release_period_ms=0.3)


def test_delayed_reference_interpolates_and_extrapolates_linearly():
    reference = np.array([1.0, 2.0, 4.0, 7.0])
    np.testing.assert_array_equal(delayed_reference(reference, 0.0), reference)
    np.testing.assert_allclose(delayed_reference(reference, 1.0), [2.0, 4.0, 7.0, 10.0])
    np.testing.assert_allclose(delayed_reference(reference, 0.25), [1.25, 2.5, 4.75, 7.75])


def test_advance_over_one_sample_is_the_model_step():
    model = _independent_model()
    x0 = to_model(holding_state_pa(0.05))
    np.testing.assert_allclose(model.advance(x0, 0.3, TS), model.step(x0, 0.3), rtol=1e-12,
                               atol=1e-12)
    # Half a sample twice is one sample (substeps of half the length, same RK4).
    half = model.advance(model.advance(x0, 0.3, TS / 2), 0.3, TS / 2)
    np.testing.assert_allclose(half, model.step(x0, 0.3), rtol=1e-6, atol=1e-9)


# --- The deadline -------------------------------------------------------------------------

WIND_DOWN_TOLERANCE_MS = 1.5
"""What a stopped solve may take beyond its deadline here (CPU time): the check before each
rollout keeps DEADLINE_RESERVE_S (0.3 ms) and twice the median rollout step free, and winding
down takes 0.02-0.7 ms (measured); the rest covers a step slower than twice the median (a
solver's set-up before its first evaluation: 0.3 ms for SNOPT on a quiet machine, up to
1.5 ms measured on a loaded one)."""


ROLLOUT_S = 1e-3
"""The rollout time the deadline tests impose: the compiled rollout plus a busy wait, so that
every solve needs longer than the deadline on any machine."""


def _slow_rollouts(controller, monkeypatch):
    original = controller.model.rollout_with_sensitivity

    def slow(*args, **kwargs):
        end = time.perf_counter() + ROLLOUT_S
        result = original(*args, **kwargs)
        while time.perf_counter() < end:
            pass
        return result

    monkeypatch.setattr(controller.model, "rollout_with_sensitivity", slow)


@pytest.mark.parametrize("solver", [Snopt(), Ipopt()], ids=["snopt", "ipopt"])
def test_a_short_deadline_is_honoured_and_applies_a_feasible_plan(solver, monkeypatch):
    """Blade-down steps with rollouts of 1 ms (a solve needs 7-30 of them) and a deadline of
    8 ms are stopped at the deadline, return within it (plus the wind-down tolerance and whatever time the process
    was not running: a time-shared machine can preempt any process), are counted, and apply
    a plan in the box and the joint range no worse than the shifted plan (the best they
    evaluated), or the shifted plan itself."""
    deadline_ms = 8.0
    settings = nmpc(solver, deadline_ms=deadline_ms)
    controller = NmpcController(P, settings, JOINT_RANGE)
    controller.solve(0.0, holding_state_pa(0.0), np.full(NP, 0.0), 0.0, np.zeros(NC))  # warm
    _slow_rollouts(controller, monkeypatch)
    previous = np.zeros(NC)
    walls, stops = [], 0
    for k, theta0 in enumerate(np.linspace(0.05, -0.1, 12)):
        state = holding_state_pa(theta0)
        reference = np.linspace(theta0 - 0.005, theta0 - 0.06, NP)
        cpu_start = time.thread_time()
        plan, record = controller.solve(k * TS, state, reference, 0.0, previous)
        preempted_ms = max(0.0, record.wall_ms - 1e3 * (time.thread_time() - cpu_start))
        walls.append(record.wall_ms - preempted_ms)
        assert record.wall_ms <= deadline_ms + WIND_DOWN_TOLERANCE_MS + preempted_ms
        assert np.all(np.isfinite(plan)) and np.all(np.abs(plan) <= 1.0)
        problem = controller.problem_at(to_model(state), reference)
        warm = shifted_plan(previous)
        if record.deadline_stop:
            stops += 1
            assert record.status == DEADLINE and not record.success
            if record.fallback:
                np.testing.assert_array_equal(plan, warm)
            else:
                assert record.inexact
                assert problem.within_joint_range(plan)
                assert problem.cost(plan) < problem.cost(warm)
        previous = plan
    assert stops >= 10  # the test stops solves (a quiet machine might finish one in time)
    assert np.median(walls) <= deadline_ms, walls  # running time, preemptions excluded


def test_a_deadline_not_reached_changes_nothing():
    """A deadline not reached changes nothing: the plans equal those of no deadline at all,
    bit for bit. The solve is deterministic: one that a loaded machine held past the deadline
    (40 ms, for a solve of about 2 ms) is repeated, five tries in all."""
    bounded = NmpcController(P, nmpc(deadline_ms=1e3 * TS), JOINT_RANGE)
    unbounded = NmpcController(P, nmpc(deadline_ms=math.inf), JOINT_RANGE)
    state, reference = holding_state_pa(0.05), np.linspace(0.052, 0.07, NP)
    for controller in (bounded, unbounded):  # first solves (cold caches) out of the way
        controller.solve(0.0, state, reference, 0.0, np.zeros(NC))
    b, _ = unbounded.solve(0.0, state, reference, 0.0, np.zeros(NC))
    walls = []
    for _ in range(5):
        a, record = bounded.solve(0.0, state, reference, 0.0, np.zeros(NC))
        walls.append(record.wall_ms)
        if not record.deadline_stop:
            break
    assert not record.deadline_stop, f"every try reached the deadline: {walls} ms"
    np.testing.assert_array_equal(a, b)


def test_deadline_before_the_first_rollout_applies_the_shifted_plan():
    """With no time for a single rollout the shifted plan is applied, and counted."""
    # Just under the wind-down reserve: the reserve alone leaves no time for a rollout (without
    # it, 0.27 ms is time for one on a warm controller).
    controller = NmpcController(P, nmpc(deadline_ms=0.9 * 1e3 * DEADLINE_RESERVE_S), JOINT_RANGE)
    previous = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    for _ in range(3):  # the first solve, cold, and two warm ones
        plan, record = controller.solve(0.0, holding_state_pa(0.05), np.full(NP, 0.06), 0.0,
                                        previous)
        assert record.deadline_stop and record.fallback and record.cost_evaluations == 0
        np.testing.assert_array_equal(plan, [0.2, 0.3, 0.4, 0.5, 0.5])


# --- The real-time iteration --------------------------------------------------------------


def _gauss_newton_step_by_numpy(x0, reference, plan):
    """-H^-1 g of the cost of eq. (15) at `plan`, from an independent model's rollout."""
    settings, model = SETTINGS.problem, _independent_model()
    states, sens = model.rollout_with_sensitivity(x0, plan, NP)
    theta, s = states[:, 0], sens[:, 0, :]
    k = np.arange(1, NP + 1)
    w = settings.q_weight * settings.q_growth ** (k - 1.0)
    w[-1] = settings.w_weight
    w, r = w * settings.cost_scale, settings.r_weight * settings.cost_scale
    d = np.eye(NC)[:-1] - np.eye(NC, k=1)[:-1]  # (D u)_n = u_n - u_{n+1}
    gradient = -2.0 * s.T @ (w * (reference - theta)) + 2.0 * r * d.T @ d @ plan
    hessian = 2.0 * s.T @ (w[:, None] * s) + 2.0 * r * d.T @ d + (8.0 * r + 1e-9) * np.eye(NC)
    return -np.linalg.solve(hessian, gradient), theta, s


@pytest.mark.parametrize("qp_solver", ["osqp", "clarabel"])
def test_rti_qp_step_is_the_gauss_newton_step_when_no_bound_is_active(qp_solver):
    backend_owner = NmpcController(P, nmpc(Rti(qp_solver=qp_solver), deadline_ms=math.inf),
                                   JOINT_RANGE)
    x0 = to_model(holding_state_pa(0.05))
    reference = np.linspace(0.0503, 0.052, NP)  # a small step: no input reaches the box
    plan = np.array([-0.05, -0.04, -0.03, -0.02, -0.02])
    expected, theta, s = _gauss_newton_step_by_numpy(x0, reference, plan)
    assert np.all(np.abs(plan + expected) < 0.9)  # the box is inactive
    assert np.all((theta + s @ expected > JOINT_RANGE[0]) & (theta + s @ expected
                                                              < JOINT_RANGE[1]))
    step, status, _ = backend_owner.backend.qp_step(backend_owner.problem_at(x0, reference),
                                                    plan)
    assert status == "kSolutionFound"
    np.testing.assert_allclose(step, expected, rtol=1e-4, atol=1e-6 * np.max(np.abs(expected)))


def test_rti_respects_the_box_and_the_linearised_joint_range():
    controller = NmpcController(P, RTI, JOINT_RANGE)
    lo, hi = JOINT_RANGE
    # A reference far above: the box binds (the command saturates at -1, raising).
    x0 = to_model(holding_state_pa(0.0))
    step, _, _ = controller.backend.qp_step(controller.problem_at(x0, np.full(NP, 0.3)),
                                            np.zeros(NC))
    assert np.all(np.abs(step) <= 1.0 + 1e-6) and np.min(step) < -1.0 + 1e-4
    # Near the upper stroke end, a reference beyond it: the linearised range binds.
    theta0 = hi - 0.02
    x0 = to_model(holding_state_pa(theta0))
    reference = np.full(NP, hi + 0.05)
    problem = controller.problem_at(x0, reference)
    plan = np.full(NC, -0.4)  # outside the deadband, where the sensitivities are not small
    step, _, _ = controller.backend.qp_step(problem, plan)
    theta, s = problem.trajectory(plan)
    predicted = theta + s @ step
    assert np.all(predicted <= hi + 1e-5) and np.all(predicted >= lo - 1e-5)
    assert np.max(predicted) > hi - 1e-4  # the constraint is active, not idle
    assert np.all(np.abs(plan + step) <= 1.0 + 1e-6)


@pytest.mark.parametrize("line_search", [True, False])
def test_rti_closed_loop_on_the_prediction_model_converges(line_search):
    """As the SNOPT closed-loop test: the prediction model as the plant, a step of 0.02 rad;
    one Gauss-Newton QP per sample must remove it (below 1e-4 rad from 1 s on)."""
    controller = NmpcController(P, nmpc(Rti(line_search=line_search), deadline_ms=math.inf),
                                JOINT_RANGE)
    plant = _independent_model()
    theta0 = 0.05
    x = to_model(holding_state_pa(theta0))
    reference = np.full(NP, theta0 + 0.02)
    plan = np.zeros(NC)
    errors = []
    for k in range(50):
        plan, record = controller.solve(k * TS, to_measured(x), reference, 0.0, plan)
        assert record.success and not record.fallback, record
        # One linearisation, and the line search's trials (one rollout each, up to four).
        assert 1 <= record.cost_evaluations <= 5
        x = plant.step(x, plan[0])
        errors.append(abs(reference[0] - x[0]))
    assert np.all(np.array(errors[24:]) < 1e-4)
    assert errors[-1] < 0.01 * errors[0]


# --- The real-time iteration's preparation and feedback phases ----------------------------


def test_prepared_iteration_round_trips_through_its_context_vector():
    rng = np.random.default_rng(7)
    prepared = PreparedIteration(rng.normal(size=6), rng.normal(size=NC), rng.normal(size=NP),
                                 rng.normal(size=(NP, NC)), rng.normal(size=(NP, 6)),
                                 rng.normal(size=(NC, NC)), rng.normal(size=NC),
                                 rng.normal(size=(NC, NC)))
    vector = prepared.to_vector()
    assert vector.shape == (PreparedIteration.size(NP, NC),)
    back = PreparedIteration.from_vector(vector, NP, NC)
    for name in ("x0", "plan", "theta", "input_sensitivity", "state_sensitivity", "hessian",
                 "gradient", "hessian_inverse"):
        np.testing.assert_array_equal(getattr(back, name), getattr(prepared, name))
    assert PreparedIteration.from_vector(PreparedIteration.none_vector(NP, NC), NP, NC) is None


def test_predicted_reference_is_exact_for_a_steadily_drifting_preview():
    """A preview theta_ref(t_k + j Ts) = a + b (k + j) + c k: shifting alone misses the drift
    c per sample; the prediction from two previews is exact (both affine)."""
    j = np.arange(1, NP + 1)

    def preview(k):
        return 0.1 + 2e-3 * (k + j) + 5e-4 * k

    np.testing.assert_allclose(predicted_reference(preview(4), preview(3)), preview(5),
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(predicted_reference(preview(4)), preview(5) - 5e-4, atol=1e-15)
    nan = np.full(NP, np.nan)
    np.testing.assert_array_equal(predicted_reference(preview(4), nan),
                                  predicted_reference(preview(4)))


def _prepared_at(controller, x_hat, reference_hat, plan):
    """The preparation of a solve at x_hat, from a problem whose prediction lands there."""
    problem = controller.problem_at(x_hat, reference_hat, state_sensitivity=True)
    return controller.backend.prepare(problem, plan)


def test_feedback_step_is_the_linear_response_to_the_measurement():
    """With no bound active, the feedback's step from the prepared plan u is
    -H^-1 (g(x0, ref) - g(x^0, ref^)) with g = 2 S^T W (theta - ref) + 2 R D^T D u and theta
    linearised in x0: computed here from an independent (complex-step) model."""
    controller = NmpcController(P, RTI, JOINT_RANGE)
    x_hat = to_model(holding_state_pa(0.05))
    reference_hat = np.linspace(0.0503, 0.052, NP)
    plan = np.array([-0.05, -0.04, -0.03, -0.02, -0.02])
    prepared = _prepared_at(controller, x_hat, reference_hat, plan)
    model = _independent_model()
    _, s_u, s_x = model.rollout_with_state_sensitivity(x_hat, prepared.plan, NP)
    s_u, s_x = s_u[:, 0, :], s_x[:, 0, :]
    dx = np.array([2e-4, 1e-3, 0.02, -0.01, 1e-4, 0.0])
    d_reference = 1e-4 * np.linspace(0.0, 1.0, NP)
    w = controller.ocp.error_weights
    hessian = (2.0 * s_u.T @ (w[:, None] * s_u) + 2.0 * controller.ocp.input_weight
               * controller.ocp.difference.T @ controller.ocp.difference
               + controller.ocp.hessian_floor * np.eye(NC))
    expected = -np.linalg.solve(hessian, 2.0 * s_u.T @ (w * (s_x @ dx - d_reference)))
    assert np.max(np.abs(expected)) > 1e-3  # a step that a wrong term would change
    plan_fb, record = controller.solve(0.0, to_measured(x_hat + dx), reference_hat
                                       + d_reference, 0.0, plan, prepared=prepared)
    assert record.prepared and record.success and record.cost_evaluations == 0
    np.testing.assert_allclose(plan_fb - prepared.plan, expected, rtol=1e-3,
                               atol=1e-4 * np.max(np.abs(expected)))
    # At the prepared state and reference themselves the feedback leaves the plan.
    plan_same, _ = controller.solve(0.0, to_measured(x_hat), reference_hat, 0.0, plan,
                                    prepared=prepared)
    np.testing.assert_allclose(plan_same, prepared.plan, atol=1e-6)


def test_feedback_linearisation_error_is_second_order_in_the_state_error():
    """theta(x^0) + d theta/d x0 (x0 - x^0) against the rollout from x0: the error falls by
    more than 3 when the state error halves (first-order correct: a wrong d theta / d x0
    leaves an error that only halves; here, across the model's smoothed kinks, it falls by 6
    to 10), and it is a small part of the correction itself."""
    controller = NmpcController(P, RTI, JOINT_RANGE)
    x_hat = to_model(holding_state_pa(0.05))
    x_hat[4] = 0.2  # the spool open: the pressures and the joint move
    prepared = _prepared_at(controller, x_hat, np.full(NP, 0.06), np.full(NC, -0.3))
    model = _independent_model()
    direction = np.array([1e-3, 1e-2, 0.2, -0.1, 5e-3, 0.1])
    errors, corrections = [], []
    for scale in (1.0, 0.5, 0.25):
        x0 = x_hat + scale * direction
        correction = prepared.state_sensitivity @ (x0 - x_hat)
        corrections.append(np.max(np.abs(correction)))
        errors.append(np.max(np.abs(prepared.theta + correction
                                    - model.rollout(x0, prepared.plan, NP)[:, 0])))
    assert errors[0] > 1e-9  # a measurable nonlinearity
    assert errors[0] / errors[1] > 3.0 and errors[1] / errors[2] > 3.0, errors
    assert errors[2] < 0.01 * corrections[2], (errors, corrections)


def test_prepared_rti_closed_loop_on_the_prediction_model_converges():
    """As the RTI closed-loop test, each solve's feedback from the previous sample's
    preparation: no rollout between the measurement and the command after the first."""
    controller = NmpcController(P, RTI, JOINT_RANGE)
    plant = _independent_model()
    theta0 = 0.05
    x = to_model(holding_state_pa(theta0))
    reference = np.full(NP, theta0 + 0.02)
    plan, prepared, previous_reference, errors = np.zeros(NC), None, None, []
    for k in range(50):
        plan, record = controller.solve(k * TS, to_measured(x), reference, 0.0, plan,
                                        prepared=prepared)
        assert record.success and not record.fallback, record
        assert record.prepared == (k > 0)
        # The first solve rolls the model out itself; a prepared one only applies the
        # linearisation prepared for it, without a rollout.
        assert (record.cost_evaluations == 0) == (k > 0), record
        prepared, rollouts = controller.prepare(to_model(to_measured(x)), reference, 0.0, 0.0,
                                                plan, previous_reference=previous_reference)
        assert prepared is not None and 1 <= rollouts <= 5
        previous_reference = reference
        x = plant.step(x, plan[0])
        errors.append(abs(reference[0] - x[0]))
    assert np.all(np.array(errors[24:]) < 1e-4)
    assert errors[-1] < 0.01 * errors[0]


def test_a_preparation_past_its_deadline_prepares_nothing():
    controller = NmpcController(P, RTI, JOINT_RANGE)
    x0 = to_model(holding_state_pa(0.05))
    prepared, rollouts = controller.prepare(x0, np.full(NP, 0.06), 0.0, 0.0, np.zeros(NC),
                                            deadline=time.perf_counter())
    assert prepared is None and rollouts == 0


# --- Command timing -----------------------------------------------------------------------


def _timing_diagram(settings, log_period):
    builder = DiagramBuilder()
    controller = builder.AddSystem(NmpcController(P, settings, JOINT_RANGE))
    theta0 = 0.05
    times = np.array([0.0, 1.0])
    values = np.vstack([theta0 + 2e-4 * np.arange(1, NP + 1) + 0.01 * times[i]
                        for i in range(2)]).T  # every solve's command differs
    reference = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        times, values)))
    state = builder.AddSystem(ConstantVectorSource(holding_state_pa(theta0)))
    builder.Connect(state.get_output_port(), controller.GetInputPort("state"))
    builder.Connect(reference.get_output_port(), controller.GetInputPort("reference"))
    logger = LogVectorOutput(controller.GetOutputPort("command"), builder, log_period)
    records = LogVectorOutput(controller.GetOutputPort("solve_record"), builder, TS)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.21)
    context = simulator.get_context()
    latest = controller.GetOutputPort("solve_record").Eval(
        controller.GetMyContextFromRoot(context))
    solves = SolveLog.from_vector_log(records.FindLog(context), latest).records
    log = logger.FindLog(context)
    return solves, log.sample_times(), log.data()[0]


def test_next_sample_applies_each_command_exactly_one_sample_later():
    solves, times, values = _timing_diagram(nmpc(command_timing="next_sample"), 0.005)
    assert len(solves) == 6 and all(r.delay_ms == pytest.approx(1e3 * TS) for r in solves)
    for t, value in zip(times, values, strict=True):
        # A publish at t sees the value held before an update at t: the command of the solve
        # two samples strictly before t's hold began acts, i.e. of t_k - Ts for t in
        # (t_k, t_k+1].
        acting = [r for r in solves if r.time_s + TS < t - 1e-9]
        expected = acting[-1].command if acting else 0.0
        assert value == expected, (t, value, expected)


def test_measured_applies_each_command_at_its_solve_time_plus_the_wall_time():
    period_ms = 1.0
    settings = nmpc(command_timing="measured", command_release_period_ms=period_ms)
    solves, times, values = _timing_diagram(settings, 0.0001)
    assert len(solves) == 6
    for record in solves:
        # The applied delay: the wall time rounded up to the release grid (half a period off
        # the samples), so at most one period later than the solve ended.
        assert record.wall_ms <= record.delay_ms <= record.wall_ms + period_ms + 1e-9
        assert (record.delay_ms / period_ms - 0.5) == pytest.approx(
            round(record.delay_ms / period_ms - 0.5), abs=1e-9)
    releases = np.array([r.time_s + 1e-3 * r.delay_ms for r in solves])
    for t, value in zip(times, values, strict=True):
        if np.min(np.abs(releases - t)) < 1e-7:
            continue  # a sample at a release instant: before or after it, by rounding
        acting = [r for r in solves if r.time_s + 1e-3 * r.delay_ms < t]
        expected = acting[-1].command if acting else 0.0
        assert value == expected, (t, value, expected)


def test_the_diagram_runs_each_preparation_after_its_command_and_keeps_it_in_the_context():
    """In the diagram, every solve after the first is a feedback phase on the preparation the
    previous update made: the same commands as the phases called in turn by hand."""
    solves, _, _ = _timing_diagram(RTI, TS)
    assert [r.prepared for r in solves] == [False] + [True] * (len(solves) - 1)
    assert all(r.preparation_ms > 0 and r.preparation_rollouts >= 1 for r in solves)
    assert all(r.cost_evaluations == 0 for r in solves[1:])
    controller = NmpcController(P, RTI, JOINT_RANGE)
    theta0 = 0.05
    state = holding_state_pa(theta0)
    plan, prepared, previous_reference = np.zeros(NC), None, None
    for record in solves:
        reference = theta0 + 2e-4 * np.arange(1, NP + 1) + 0.01 * record.time_s
        plan, by_hand = controller.solve(record.time_s, state, reference, 0.0, plan,
                                         prepared=prepared)
        assert by_hand.command == record.command, record.time_s
        prepared, _ = controller.prepare(to_model(state), reference, 0.0, 0.0, plan,
                                         previous_reference=previous_reference)
        previous_reference = reference


def test_the_garbage_collector_is_kept_out_of_the_update(monkeypatch):
    """A full collection (29 ms measured) inside a solve would miss the deadline: the update
    runs with the collector off and leaves it as it found it."""
    import gc

    seen = []
    original = NmpcController._solve  # what the update calls

    def solve(self, *args, **kwargs):
        seen.append(gc.isenabled())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(NmpcController, "_solve", solve)
    assert gc.isenabled()
    solves, _, _ = _timing_diagram(RTI, TS)
    assert seen and not any(seen) and gc.isenabled()
    gc.disable()
    try:  # a caller's disabled collector stays disabled
        _timing_diagram(RTI, TS)
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_preparation_metrics_summarise_the_records():
    from dozer_drake.analysis.metrics import preparation_metrics
    from dozer_drake.control.records import SolveRecord

    def record(k, preparation_ms, prepared):
        return SolveRecord(time_s=k * TS, wall_ms=0.3, success=True, status="kSolutionFound",
                           cost_evaluations=0, cost=1.0, command=0.1, fallback=False,
                           preparation_ms=preparation_ms, prepared=prepared,
                           preparation_rollouts=2 + k % 2).to_vector()

    times = [0.5, 0.7, 0.6, 0.9, 0.4]
    log = SolveLog(np.array([record(k, ms, k > 0) for k, ms in enumerate(times)]))
    metrics = preparation_metrics(log)
    assert metrics["preparation_ms_median"] == pytest.approx(0.6)
    assert metrics["preparation_ms_max"] == pytest.approx(0.9)
    assert metrics["preparation_ms_p99"] == pytest.approx(np.percentile(times, 99))
    assert metrics["preparation_rollouts_mean"] == pytest.approx(2.4)
    assert metrics["prepared_solves"] == 4
    none = preparation_metrics(SolveLog(np.array([record(0, 0.0, False)])))
    assert none["preparation_ms_median"] is None and none["prepared_solves"] == 0
