"""The CasADi peer (dozer_drake.control.casadi_backend) poses the NMPC's own problem: its
rollout equals the numpy prediction model's, its cost equals the single-shooting evaluation of
the same Ocp, and IPOPT on it reaches the optimum SNOPT reaches through NmpcController."""

import dataclasses
import math

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from dozer_drake.model import physics  # noqa: E402
from dozer_drake.control.casadi_backend import CasadiBackend  # noqa: E402
from dozer_drake.control.ocp import Ocp, OcpData, ShootingProblem  # noqa: E402
from dozer_drake.systems.nmpc import NmpcController  # noqa: E402
from dozer_drake.parameters import MachineParams  # noqa: E402
from dozer_drake.model.prediction import ModelSmoothing, PredictionModel, model_state  # noqa: E402
from dozer_drake.control.backends import solver_settings  # noqa: E402
from dozer_drake.nmpc_settings import Nmpc, TimingSettings  # noqa: E402

P = MachineParams()
# The solvers' results compared, not the machine's load.
SETTINGS = Nmpc(timing=TimingSettings(deadline_ms=math.inf))
SMOOTHING = ModelSmoothing(SETTINGS.model.friction_smoothing_m_s,
                           SETTINGS.model.opening_smoothing)
JOINT_RANGE = physics.joint_range(P.arm, P.cylinder)
NP, NC = SETTINGS.problem.prediction_horizon, SETTINGS.problem.control_horizon
MPA = 1e6

# (theta, theta_dot, p_a [Pa], p_b [Pa], x_v, x_v_dot): lowering with the valve open, raising
# at a large opening, at rest with the valve nearly centred, chamber A below the return
# pressure (make-up valve), chamber B above the relief setting. (Not past the end of stroke: the
# end stop's stiffness makes RK4 at Ts / substeps diverge there, in every backend alike.)
STATES = [
    (0.02, -0.05, 2.0e6, 8.0e6, 0.45, 1.5),
    (0.10, 0.08, 12.0e6, 4.0e6, -0.72, -3.0),
    (0.05, 0.0, 5.0e6, 9.683e6, 0.05, 0.1),
    (-0.10, -0.10, 0.2e6, 6.0e6, 0.8, 0.0),
    (0.15, 0.02, 3.0e6, 25.5e6, 0.32, 0.4),
]
PLANS = [np.array([0.6, 0.3, -0.2, 0.1, 0.9]), np.array([-1.0, -1.0, 0.5, 1.0, 1.0]),
         np.zeros(NC)]


@pytest.fixture(scope="module")
def numpy_model():
    return PredictionModel(P, SETTINGS.timing.sample_time_s, SETTINGS.model.substeps, SMOOTHING)


@pytest.fixture(scope="module")
def ocp(numpy_model):
    """The peer backend, built from the Ocp and the numpy model's constants."""
    return CasadiBackend(Ocp.from_settings(SETTINGS.problem, JOINT_RANGE), numpy_model,
                         solver_settings("casadi-ipopt"))


def _model_state(state):
    return model_state(*state)


def test_build_leaves_casadi_as_it_was(ocp):
    assert not hasattr(ca.SX, "real")
    with pytest.raises(TypeError):
        ca.SX.sym("a") | ca.SX.sym("b")
    assert ocp.build_time_s > 0


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("plan_index", range(len(PLANS)))
@pytest.mark.parametrize("tau_ext, pitch", [(0.0, 0.0), (2.0e4, -0.06)])
def test_rollout_equals_numpy_model(ocp, numpy_model, state, plan_index, tau_ext, pitch):
    x0, plan = _model_state(state), PLANS[plan_index]
    expected = numpy_model.rollout(x0, plan, NP, tau_ext, pitch)
    got = np.asarray(ocp.rollout_function(x0, plan, tau_ext, pitch))
    assert got.shape == (NP, 6)
    scale = np.maximum(np.abs(expected), 1e-3 * np.max(np.abs(expected), axis=0))
    np.testing.assert_array_less(np.abs(got - expected) / scale, 1e-10)


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("plan_index", range(len(PLANS)))
def test_cost_equals_the_shooting_problem(ocp, numpy_model, state, plan_index):
    x0, plan = _model_state(state), PLANS[plan_index]
    reference = state[0] + np.linspace(-0.01, 0.02, NP)
    problem = ShootingProblem(numpy_model, Ocp.from_settings(SETTINGS.problem, JOINT_RANGE),
                              OcpData(x0, reference))
    expected = problem.cost(plan)
    got = float(ocp.cost_function(plan, x0, reference, 0.0, 0.0))
    assert got == pytest.approx(expected, rel=1e-10)


def test_solve_reaches_snopts_optimum():
    """Lowering with the valve open (outside the deadband), asked to keep lowering at 0.1 rad/s:
    a well-posed problem with an interior optimum, where both solvers must find the same plan."""
    state = np.array(STATES[0])
    reference = state[0] - 0.004 * np.arange(1, NP + 1)
    previous_plan = np.zeros(NC)
    snopt = NmpcController(P, SETTINGS, JOINT_RANGE)
    peer = NmpcController(
        P, dataclasses.replace(SETTINGS, solver=solver_settings("casadi-ipopt")), JOINT_RANGE)
    plan_snopt, record_snopt = snopt.solve(0.0, state, reference, 0.0, previous_plan)
    plan_peer, record_peer = peer.solve(0.0, state, reference, 0.0, previous_plan)
    assert record_snopt.success and record_peer.success, (record_snopt, record_peer)
    assert not record_peer.fallback
    assert record_peer.status == "Solve_Succeeded"
    assert record_peer.cost_evaluations > 0  # IPOPT's iteration count
    assert np.all(np.abs(plan_peer) < 1.0)  # interior: the box is not what decides it
    np.testing.assert_allclose(plan_peer, plan_snopt, atol=1e-4)
    assert record_peer.cost == pytest.approx(record_snopt.cost, rel=1e-6)
    # The peer's reported cost is its own NLP's value at its plan.
    assert record_peer.cost == pytest.approx(
        float(peer.backend.cost_function(plan_peer, _model_state(state), reference, 0.0, 0.0)),
        rel=1e-12)


def test_peer_solves_the_constrained_nlp_only_when_needed():
    """As NmpcController's programs: from rest with the upper joint limit 0.004 rad above the
    blade and a reference 0.02 rad up, the box-only plan crosses the limit, so the peer solves
    the NLP with the constraint and its plan stays inside, as SNOPT's does; with the limit far
    away the box-only plan stands."""
    theta0 = 0.05
    p_a, p_b = physics.holding_pressures(P.arm, P.cylinder, theta0, 5.0e6)
    state = np.array([theta0, 0.0, p_a, p_b, 0.0, 0.0])
    reference = np.full(NP, theta0 + 0.02)
    for margin, needed in ((0.3, False), (0.004, True)):
        joint_range = (JOINT_RANGE[0], theta0 + margin)
        peer = NmpcController(
            P, dataclasses.replace(SETTINGS, solver=solver_settings("casadi-ipopt")), joint_range)
        snopt = NmpcController(P, SETTINGS, joint_range)
        plan_peer, record_peer = peer.solve(0.0, state, reference, 0.0, np.zeros(NC))
        plan_snopt, record_snopt = snopt.solve(0.0, state, reference, 0.0, np.zeros(NC))
        assert record_peer.success and record_snopt.success
        assert record_peer.joint_constrained == record_snopt.joint_constrained == needed
        theta = peer.backend.rollout_function(_model_state(state), plan_peer, 0.0, 0.0)
        assert np.max(np.asarray(theta)[:, 0]) <= joint_range[1] + 1e-6
        # At the active limit the cost is steep in theta (about 1.5e5 per rad here): SNOPT
        # stops up to its feasibility tolerance (1.7e-6 rad measured) beyond the limit, a
        # cost about 2e-4 lower than the peer's exactly feasible optimum.
        assert record_peer.cost == pytest.approx(record_snopt.cost,
                                                 rel=5e-4 if needed else 1e-4)
