"""PredictionModel (paper eqs. 13-14): its continuous dynamics against the plant's own systems
and the MultibodyPlant, its exact sensitivities against finite differences, RK4 substep
convergence, the input held after Nc, and a closed valve holding still."""

import functools
import inspect
import math
from pathlib import Path

import numpy as np
import pytest
from known_limits import stroke_end_stall

from dozer_drake.model import physics, plant_rates, prediction
from dozer_drake.model.backends import make_prediction_model
from dozer_drake.systems.hydraulics import CylinderHydraulics
from dozer_drake.parameters import MachineParams
from dozer_drake.systems.plant import ARM_JOINT
from dozer_drake.model.prediction import ModelSmoothing, PredictionModel
from dozer_drake.nmpc_settings import Nmpc, PredictionModelSettings
from dozer_drake.systems.valve import SpoolValve

P = MachineParams()
SETTINGS = Nmpc().model
"""The prediction model's default settings (nmpc.model)."""
TS = Nmpc().timing.sample_time_s
NP, NC = Nmpc().problem.prediction_horizon, Nmpc().problem.control_horizon
DEFAULT_SMOOTHING = ModelSmoothing(SETTINGS.friction_smoothing_m_s, SETTINGS.opening_smoothing)
# The plant's exact forms as closely as the model can take them: the plant's own 1 mm/s friction
# band, and opening and limit-valve corners rounded over widths so small that, at states at least
# 1e-3 of spool travel / 1 kPa away from a corner, the rounding differs from the kink by less
# than 1e-15 relative (see _rounding_gap).
PLANT_FORMS = ModelSmoothing(friction_velocity_m_s=P.cylinder.friction_regularization_m_s,
                             opening_smoothing=1e-9, limit_valve_smoothing_pa=1e-6)
# The plant's exactly closed deadband with the controller's friction band: RK4 at the default
# h = Ts / 6 is unstable at rest with the plant's 1 mm/s band (the friction's slope f_s / w gives
# the joint a damping rate count J^2 f_s / (w J_b) = 756 1/s, beyond RK4's 2.79 / h = 418 1/s),
# so a multi-step rollout takes the controller's 5 mm/s band (151 1/s).
CLOSED_DEADBAND = ModelSmoothing(friction_velocity_m_s=SETTINGS.friction_smoothing_m_s,
                                 opening_smoothing=1e-9, limit_valve_smoothing_pa=1e-6)
MPA = 1e6


def _settings(backend: str) -> PredictionModelSettings:
    """The default model settings (their smoothing is DEFAULT_SMOOTHING) on a backend."""
    return PredictionModelSettings(backend=backend)


def _model(smoothing=DEFAULT_SMOOTHING, substeps=SETTINGS.substeps, params=P):
    return PredictionModel(params, TS, substeps, smoothing)


def _holding_state(theta, p_a_pa=5.0e6):
    """At rest, valve centred, with the chamber pressures that hold the blade at theta."""
    p_a, p_b = physics.holding_pressures(P.arm, P.cylinder, theta, p_a_pa)
    return np.array([theta, 0.0, p_a / MPA, p_b / MPA, 0.0, 0.0])


# (theta, theta_dot, p_a [Pa], p_b [Pa], x_v, x_v_dot, u): at rest in the deadband, lowering,
# raising at full command, the make-up valve feeding chamber A (p_a below the 0.3 MPa return
# pressure), the port relief open on chamber B (above 25 MPa), and the piston past full
# retraction (theta above the 0.320 rad joint range: end stop acting).
STATES = [
    (0.05, 0.0, 5.0e6, 9.683e6, 0.05, 0.1, 0.08),
    (0.02, -0.05, 2.0e6, 8.0e6, 0.45, 1.5, 0.6),
    (0.10, 0.08, 12.0e6, 4.0e6, -0.72, -3.0, -0.9),
    (-0.10, -0.10, 0.2e6, 6.0e6, 0.8, 0.0, 1.0),
    (0.15, 0.02, 3.0e6, 25.5e6, 0.32, 0.4, 0.3),
    (0.325, 0.01, 1.0e6, 7.0e6, -0.2, 0.0, -0.25),
]


def _plant_rates(theta, theta_dot, p_a, p_b, x_v, x_v_dot, u):
    """The plant systems' derivatives at this state: SpoolValve's [x_v_dot, x_v_ddot] and its
    openings, fed into CylinderHydraulics' [dp_a, dp_b] (MPa/s) and joint torque (N m)."""
    valve = SpoolValve(P.valve)
    valve_context = valve.CreateDefaultContext()
    valve.set_spool(valve_context, x_v, x_v_dot)
    valve.GetInputPort("command").FixValue(valve_context, [u])
    # The valve's state holds the rate over the natural frequency.
    spool_rates = (valve.EvalTimeDerivatives(valve_context).CopyToVector()
                   * [1.0, P.valve.natural_frequency_rad_s])
    openings = valve.GetOutputPort("opening").Eval(valve_context)
    hydraulics = CylinderHydraulics(P)
    context = hydraulics.CreateDefaultContext()
    hydraulics.GetInputPort("opening").FixValue(context, openings)
    hydraulics.GetInputPort("joint_state").FixValue(context, [theta, theta_dot])
    hydraulics.set_pressures(context, p_a, p_b)
    pressure_rates = hydraulics.EvalTimeDerivatives(context).CopyToVector()
    torque = hydraulics.GetOutputPort("joint_torque").Eval(context)[0]
    return spool_rates, pressure_rates, torque


@pytest.mark.parametrize("state", STATES)
def test_dynamics_equal_the_plant_systems_derivatives(state):
    theta, theta_dot, p_a, p_b, x_v, x_v_dot, u = state
    spool_rates, pressure_rates, torque = _plant_rates(*state)
    x = np.array([theta, theta_dot, p_a / MPA, p_b / MPA, x_v, x_v_dot])
    xdot = _model(PLANT_FORMS).dynamics(x, u)
    assert xdot[0] == theta_dot
    assert xdot[4] == x_v_dot
    np.testing.assert_allclose(xdot[5], spool_rates[1], rtol=1e-13, atol=1e-9)
    # Pressure rates in MPa/s in both; they reach 1e5 MPa/s, so compare relatively.
    np.testing.assert_allclose(xdot[2:4], pressure_rates, rtol=1e-11, atol=1e-9)
    expected_theta_ddot = physics.joint_acceleration(P.arm, torque, theta)
    np.testing.assert_allclose(xdot[1], expected_theta_ddot, rtol=1e-11, atol=1e-9)


@pytest.mark.parametrize("tau_ext", [0.0, 2.0e4, -3.5e4])
def test_theta_ddot_equals_the_multibody_plant_forward_dynamics(plant, tau_ext):
    """Eq. (1) of the model against the MultibodyPlant with the body at rest: joint 1's row of
    M vdot = g + tau gives theta_ddot = (tau + g_1 - tau_ext) / M_11 (a single revolute on a still
    base has no bias term)."""
    theta, theta_dot, p_a, p_b, x_v, x_v_dot, u = STATES[1]
    _, _, torque = _plant_rates(*STATES[1])
    context = plant.CreateDefaultContext()
    joint = plant.GetJointByName(ARM_JOINT)
    joint.set_angle(context, theta)
    joint.set_angular_rate(context, theta_dot)
    i = joint.velocity_start()
    mass = plant.CalcMassMatrix(context)
    gravity = plant.CalcGravityGeneralizedForces(context)
    bias = plant.CalcBiasTerm(context)
    expected = (torque + gravity[i] - tau_ext - bias[i]) / mass[i, i]
    model = _model(PLANT_FORMS)
    x = np.array([theta, theta_dot, p_a / MPA, p_b / MPA, x_v, x_v_dot])
    assert model.dynamics(x, u, tau_ext)[1] == pytest.approx(expected, rel=1e-10)


def _rounding_gap(distance, width):
    """The most a corner rounded over width w may differ from its kink max(a, 0) at distance
    |a|: at most w, and at most w^2 / |a| away from the corner. Any width-w rounding the model
    may use satisfies it: softplus, w log(1 + e^(-|a|/w)) <= min(w ln 2, w e^(-|a|/w)), and the
    hyperbolic (a + sqrt(a^2 + w^2)) / 2, gap <= min(w / 2, w^2 / (4 |a|))."""
    distance = np.abs(np.asarray(distance, dtype=float))
    return np.minimum(width, width**2 / np.maximum(distance, 1e-300))


def _limit_valve_rounding_gap(distance, width):
    """The same for the limit valves' quartic rounding (physics._rounded_ramp) by hand: zero
    beyond |a| = w / 2, and inside at most its value at the corner, 3 w / 32 (the gap
    (a + h)^3 (3h - a) / (16 h^3) - max(a, 0), h = w / 2, is even in a and falls with |a|)."""
    distance = np.abs(np.asarray(distance, dtype=float))
    return (distance < 0.5 * width) * 3.0 * width / 32.0


def _opening_error_bound(table, s, width):
    """Bound on |smoothed - exact| opening of a table at travel s: each corner (breakpoint s_i
    with slope change c_i) contributes at most |c_i| times its rounding gap."""
    knots = np.asarray(table.spool_position)
    slopes = np.diff(table.opening) / np.diff(knots)
    changes = np.diff(np.concatenate([[0.0], slopes, [0.0]]))
    return float(np.sum(np.abs(changes) * _rounding_gap(s - knots, width)))


@pytest.mark.parametrize("state", STATES[:3])
def test_default_smoothing_stays_within_its_corner_bounds(state):
    """With the controller's default smoothing, the pressure rates differ from the plant's by no
    more than the rounded corners allow: each opening by its rounding gap, each orifice flow by
    K_v gap v(dp), each chamber rate by beta / V times that flow per cylinder; theta_ddot by the
    tanh(v / 5 mm/s) vs tanh(v / 1 mm/s) friction difference."""
    theta, theta_dot, p_a, p_b, x_v, x_v_dot, u = state
    _, pressure_rates, torque = _plant_rates(*state)
    x = np.array([theta, theta_dot, p_a / MPA, p_b / MPA, x_v, x_v_dot])
    xdot = _model().dynamics(x, u)
    valve, cyl, w = P.valve, P.cylinder, DEFAULT_SMOOTHING.opening_smoothing
    kv, pt = valve.flow_coefficient_m3_s_sqrt_pa, valve.laminar_transition_pa

    def flow_gap(table, s, dp):
        return kv * _opening_error_bound(table, s, w) * abs(physics.signed_sqrt(dp, pt))

    gap_a = (flow_gap(valve.table_pa, x_v, cyl.supply_pressure_pa - p_a)
             + flow_gap(valve.table_at, -x_v, p_a - cyl.return_pressure_pa))
    gap_b = (flow_gap(valve.table_pb, -x_v, cyl.supply_pressure_pa - p_b)
             + flow_gap(valve.table_bt, x_v, p_b - cyl.return_pressure_pa))
    w_p = DEFAULT_SMOOTHING.limit_valve_smoothing_pa
    v_a, v_b = physics.chamber_volumes(cyl, physics.piston_position(P.arm, cyl, theta))
    bounds = []
    for gap, p, volume in ((gap_a, p_a, v_a), (gap_b, p_b, v_b)):
        limit_gap = (cyl.makeup_conductance_m3_s_pa
                     * _limit_valve_rounding_gap(cyl.return_pressure_pa - p, w_p)
                     + cyl.relief_conductance_m3_s_pa
                     * _limit_valve_rounding_gap(p - cyl.relief_pressure_pa, w_p))
        bounds.append(cyl.bulk_modulus_pa / volume * (gap / cyl.count + limit_gap) / MPA)
    difference = np.abs(xdot[2:4] - pressure_rates)
    assert np.all(difference <= 1.0001 * np.array(bounds) + 1e-9 * np.abs(pressure_rates))
    # The bound means something: a few % of the metering rates here (the nearest corners 0.05
    # of travel away, 5 widths), and a deadband leak of a few MPa/s where the plant is closed
    # (rates while metering are 10-1000 MPa/s).
    assert np.all(np.array(bounds) < 0.05 * np.abs(pressure_rates) + 5.0), bounds

    piston_dot = physics.moment_arm(P.arm, theta) * theta_dot
    stribeck = (cyl.coulomb_friction_n + (cyl.static_friction_n - cyl.coulomb_friction_n)
                * np.exp(-(piston_dot / cyl.stribeck_velocity_m_s) ** 2))
    friction_gap = stribeck * abs(np.tanh(piston_dot / DEFAULT_SMOOTHING.friction_velocity_m_s)
                                  - np.tanh(piston_dot / cyl.friction_regularization_m_s))
    theta_ddot_bound = (cyl.count * abs(physics.moment_arm(P.arm, theta)) * friction_gap
                        / P.arm.inertia_about_joint_kg_m2)
    expected = physics.joint_acceleration(P.arm, torque, theta)
    assert abs(xdot[1] - expected) <= 1.0001 * theta_ddot_bound + 1e-10 * abs(expected)


# --- Sensitivities -------------------------------------------------------------------------

RNG = np.random.default_rng(20240611)
_RAISING = np.array([0.062, 0.025, 6.65, 14.74, -0.4, 0.0])
SENSITIVITY_CASES = [
    ("rest, u = 0 (deadband)", _holding_state(0.05), np.zeros(NC)),
    ("rest, small u (deadband)", _holding_state(0.05), np.full(NC, 0.05)),
    ("rest, random small u", _holding_state(-0.1, 3.0e6), RNG.uniform(-0.12, 0.12, NC)),
    # Lowering with chamber A near the return pressure: the make-up valve's rounded corner.
    ("lowering", np.array([0.0346, -0.0301, 0.396, 3.794, 0.4, 0.0]),
     np.array([0.4, 0.45, 0.35, 0.2, 0.1])),
    ("raising, random u", _RAISING, RNG.uniform(-1.0, 1.0, NC)),
    # The valve closed while the arm still falls: chamber A empties to the make-up valve, fully
    # open (lambda up to 1170 1/s, 7.8 per substep; `_STIFF_X0`).
    ("make-up open", _holding_state(0.05, 1.0e6) + np.array([0, -0.1, 0, 0, 0, 0]),
     np.zeros(NC)),
    ("raising, saturating", _RAISING, np.array([-0.4, -0.6, -1.0, -1.0, -0.8])),
]


def _richardson_difference(model, x0, inputs, h):
    """d x_k / d u_j by central differences of rollout, Richardson-extrapolated over h and h/2
    (truncation O(h^4))."""
    def central(step):
        jac = np.zeros((NP, 6, inputs.size))
        for j in range(inputs.size):
            e = np.zeros(inputs.size)
            e[j] = step
            jac[:, :, j] = (model.rollout(x0, inputs + e, NP)
                            - model.rollout(x0, inputs - e, NP)) / (2 * step)
        return jac

    return (4.0 * central(h / 2) - central(h)) / 3.0


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("name, x0, inputs", SENSITIVITY_CASES,
                         ids=[c[0] for c in SENSITIVITY_CASES])
def test_sensitivities_equal_finite_differences(name, x0, inputs, backend):
    """The sensitivities of either backend against central differences of the (numpy)
    rollout."""
    model = _model()
    states, sensitivity = make_prediction_model(P, TS, _settings(backend)).rollout_with_sensitivity(
        x0, inputs, NP)
    assert states.shape == (NP, 6) and sensitivity.shape == (NP, 6, NC)
    np.testing.assert_allclose(states, model.rollout(x0, inputs, NP), rtol=1e-12, atol=1e-12)
    expected = _richardson_difference(model, x0, inputs, 2e-5)
    # Relative per state component (each of theta, rates, pressures in MPa, spool has its own
    # scale): the error of every entry against the largest sensitivity of that component.
    # The extrapolated differences are good to about 1e-8 here (truncation ~h^4, rounding
    # ~1e-16 |x| / h).
    scale = np.max(np.abs(expected), axis=(0, 2))
    assert np.all(scale > 0)
    relative = np.max(np.abs(sensitivity - expected), axis=(0, 2)) / scale
    assert np.all(relative < 1e-6), relative
    # Causality: x_k does not depend on inputs applied after step k.
    for k in range(min(NP, NC)):
        np.testing.assert_array_equal(sensitivity[k, :, k + 1:], 0.0)


# --- Discretisation ------------------------------------------------------------------------


@functools.cache
def _steady_flow_state(spool):
    """The state after 0.5 s of flow at a constant spool position (RK4 at 1 ms), from rest at
    theta = 0.05 with the spool already there: the spool sits still inside one linear segment of
    every opening table, so the flow is smooth over the next horizon."""
    x0 = _holding_state(0.05)
    x0[4] = spool
    return PredictionModel(P, 0.5, 500, DEFAULT_SMOOTHING).step(x0, spool)


@functools.cache
def _reference_rollout(case):
    """(x0, inputs, the 400-substep rollout) of a named discretisation case."""
    if case == "transient":
        # From rest in the deadband, a plan that swings the spool through its deadband corners
        # into metering and back (non-smooth regime).
        x0, inputs = _holding_state(0.05), np.array([0.4, 0.5, 0.5, 0.3, 0.3])
    else:
        spool = {"steady lowering": 0.6, "steady raising": -0.4}[case]
        x0, inputs = _steady_flow_state(spool), np.full(NC, spool)
    return x0, inputs, _model(substeps=400).rollout(x0, inputs, NP)


@pytest.mark.parametrize("case", ["steady lowering", "steady raising"])
def test_rk4_error_shrinks_by_2_to_the_4_per_doubling(case):
    x0, inputs, reference = _reference_rollout(case)
    substeps = [4, 8, 16, 32, 64]
    errors = [np.max(np.abs(_model(substeps=n).rollout(x0, inputs, NP)[:, 0] - reference[:, 0]))
              for n in substeps]
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    # Fourth order: 16 per halving of the step; the reference's own error (~(64/400)^4 of the
    # finest) is negligible.
    assert np.all((ratios > 12.0) & (ratios < 21.0)), (errors, ratios)


def test_rk4_error_decreases_with_substeps_in_a_transient():
    x0, inputs, reference = _reference_rollout("transient")
    errors = [np.max(np.abs(_model(substeps=n).rollout(x0, inputs, NP)[:, 0] - reference[:, 0]))
              for n in (4, 8, 16, 32, 64)]
    assert np.all(np.diff(errors) < 0), errors


@pytest.mark.parametrize("case", ["transient", "steady lowering", "steady raising"])
def test_default_substeps_predict_theta_within_1e_4_rad(case):
    x0, inputs, reference = _reference_rollout(case)
    predicted = _model().rollout(x0, inputs, NP)
    # 1e-4 rad is 0.34 mm at the blade edge (3.4 m from joint 1), a tenth of the tracking
    # tolerance of the scenarios.
    assert np.max(np.abs(predicted[:, 0] - reference[:, 0])) < 1e-4


# --- The exponential step of the limit valves (ETD-RK4) ------------------------------------


def _phi_exact(k, z):
    """phi_k(z) = (e^z - sum_(n<k) z^n / n!) / z^k in 60-digit decimal arithmetic."""
    from decimal import Decimal, getcontext

    getcontext().prec = 60
    z = Decimal(float(z))
    if z == 0:
        return 1.0 / math.factorial(k)
    return float((z.exp() - sum(z**n / math.factorial(n) for n in range(k))) / z**k)


def test_phi_functions_equal_their_closed_forms_in_high_precision():
    """prediction.phi_functions (series below |z| = 1, closed forms beyond) against the closed
    forms evaluated with 60 digits, over the stiffness range lambda h in [0, 1000]."""
    zs = np.concatenate([[0.0, -1.0, -1.0 + 1e-12, -1.0 - 1e-12],
                         -np.logspace(-10, 3, 120)])
    for z in zs:
        got = prediction.phi_functions(z)
        for k in range(4):
            expected = _phi_exact(k + 1, z)
            assert abs(got[k] - expected) <= 2e-15 * abs(expected), (k + 1, z)


def test_etd_weights_slope_equals_the_complex_step():
    """etd_weights_slope against the complex-step derivative of etd_weights (both sides of the
    series' switch at |z| = 1)."""
    for z in (0.0, -1e-7, -0.3, -0.999, -1.001, -7.8, -53.0, -400.0):
        expected = np.imag(prediction.etd_weights(z + 1e-30j)) / 1e-30
        np.testing.assert_allclose(prediction.etd_weights_slope(z), expected, rtol=1e-13,
                                   atol=1e-15, err_msg=str(z))  # w_3' = 0 at z = 0


def test_stiff_part_takes_out_what_rk4_cannot_integrate():
    """stiff_part: its slope against the complex step; what it leaves to the RK4-like stages,
    (lambda - stiff_part) h, is at most z0 / 2 (reached at lambda h = z0), well inside RK4's
    stability limit 2.78; it takes out almost nothing of a mild relaxation and almost all of
    a stiff one."""
    h = 0.04 / 6
    lam_h = np.concatenate([[0.0, prediction.STIFF_SCALE], np.logspace(-4, 4, 400)])
    lam = lam_h / h
    left = (lam - prediction.stiff_part(lam, h)) * h
    assert np.max(left) <= 0.5 * prediction.STIFF_SCALE * (1 + 1e-12)
    assert np.max(left) == pytest.approx(0.5 * prediction.STIFF_SCALE, rel=1e-12)
    assert prediction.stiff_part(0.1 / h, h) * h < 1e-3 and left[-1] < 1e-3
    expected = np.imag(prediction.stiff_part(lam + 1e-30j, h)) / 1e-30
    np.testing.assert_allclose(prediction.stiff_part_slope(lam, h), expected, rtol=1e-13,
                               atol=1e-60)  # the complex step's own h^2 term at lambda = 0


def test_etd_stages_solve_a_stiff_scalar_relaxation_exactly():
    """The step's stages (`_etd_half`, `_etd_third`, `_etd_combine`, as `etd_rk4_step` chains
    them) on dp/dt = -lambda p + g with N = g constant: the exact solution
    p0 e^(-lambda h) + g (1 - e^(-lambda h)) / lambda, from non-stiff to far beyond RK4's
    stability (lambda h = 2.8); with lambda = 0, classic RK4 on the other components."""
    h, p0, g = 0.04 / 6, 0.8, 3.0
    for lam_h in (0.0, 1e-6, 0.4, 2.8, 7.8, 53.0, 2000.0):
        lam = lam_h / h
        weights = prediction.etd_weights(-lam_h)
        frozen = (0.0, 1.0, g, 0.0, 0.0, 0.0)  # N on theta_dot and p_a, constant
        x = (0.0, 0.0, p0, 0.0, 0.0, 0.0)
        a = prediction._etd_half(x, frozen, h, weights, weights)
        b = prediction._etd_half(x, frozen, h, weights, weights)
        c = prediction._etd_third(x, frozen, frozen, h, weights, weights)
        assert a == b
        x_next = prediction._etd_combine(x, h, frozen, frozen, frozen, frozen, weights, weights)
        decay = math.exp(-lam_h)
        exact = p0 * decay + (g * h if lam_h == 0 else -g * math.expm1(-lam_h) / lam)
        assert x_next[2] == pytest.approx(exact, rel=1e-14), lam_h
        # The half-step stage is the exact solution at h / 2, the third at h.
        half = p0 * math.exp(-lam_h / 2) + (g * h / 2 if lam_h == 0
                                            else -g * math.expm1(-lam_h / 2) / lam)
        assert a[2] == pytest.approx(half, rel=1e-14)
        assert c[2] == pytest.approx(exact, rel=1e-14)
        assert x_next[1] == pytest.approx(h, rel=1e-15)  # RK4 on a constant rate


def test_etd_step_is_classic_rk4_where_the_limit_valves_are_closed():
    """Between the cracking pressures (lambda = 0) one step equals the classic RK4 step
    computed here from lumped_dynamics."""
    model = _model()
    c, h = model.constants, model._step
    x = tuple(_holding_state(0.05, 3.0e6) + np.array([0, 0.02, 0, 0, 0.3, 1.0]))
    assert prediction.limit_relaxation(c, x[0], x[2], x[3], h) == (0.0, 0.0)

    def f(y):
        return np.array(prediction.lumped_dynamics(c, *y, 0.4, 0.0, 0.0))

    x0 = np.array(x)
    k1 = f(x0)
    k2 = f(x0 + h / 2 * k1)
    k3 = f(x0 + h / 2 * k2)
    k4 = f(x0 + h * k3)
    classic = x0 + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(prediction.etd_rk4_step(c, x, 0.4, 0.0, 0.0, h), classic,
                               rtol=1e-14, atol=1e-14)


_STIFF_X0 = dict((name, x0) for name, x0, _ in SENSITIVITY_CASES)["make-up open"]


def test_stiff_case_opens_the_make_up_valve_beyond_rk4_stability():
    """The set-up of the next test: along a fine rollout from _STIFF_X0 the make-up valve on A
    opens fully, with lambda h at Ts / 6 above RK4's stability limit 2.8."""
    x, largest = _STIFF_X0.copy(), 0.0
    small = PredictionModel(P, TS / 200, 1, DEFAULT_SMOOTHING)
    for _ in range(2000):
        x = small.step(x, 0.0)
        piston = physics.piston_position(P.arm, P.cylinder, x[0])
        largest = max(largest, physics.limit_valve_relaxation_rates(
            P.cylinder, piston, x[2] * MPA, x[3] * MPA,
            DEFAULT_SMOOTHING.limit_valve_smoothing_pa)[0])
    assert largest * TS / SETTINGS.substeps > 2.8


def test_etd_error_shrinks_at_fourth_order_with_the_make_up_valve_open():
    """Convergence against a tight reference (2000 substeps) of the full model, through the
    make-up valve's opening and closing: the error of theta falls monotonically with the
    substeps and at about fourth order (a factor 8^3.5 or more from 12 to 96 substeps), and
    at the default 6 substeps it is below 0.3 mrad (the classic RK4 there: about 0.6 mrad)."""
    inputs = np.zeros(NC)
    reference = _model(substeps=2000).rollout(_STIFF_X0, inputs, NP)[:, 0]
    substeps = (6, 12, 24, 48, 96)
    errors = [np.max(np.abs(_model(substeps=n).rollout(_STIFF_X0, inputs, NP)[:, 0]
                            - reference)) for n in substeps]
    assert np.all(np.diff(errors) < 0), errors
    assert errors[1] / errors[-1] > 8.0**3.5, errors
    assert errors[0] < 3e-4, errors


# --- Horizon and holding -------------------------------------------------------------------


@pytest.mark.parametrize("x0, inputs", [(_holding_state(0.05), np.array([0.3, 0.5, -0.2, 0.4,
                                                                         0.35])),
                                        (_RAISING, RNG.uniform(-1.0, 1.0, NC))])
def test_last_input_is_held_after_the_control_horizon(x0, inputs):
    model = _model()
    held = np.concatenate([inputs, np.full(NP - NC, inputs[-1])])
    np.testing.assert_allclose(model.rollout(x0, inputs, NP), model.rollout(x0, held, NP),
                               rtol=1e-14, atol=1e-14)
    # And it is not the same as holding any other value (the test can tell).
    other = held.copy()
    other[NC:] = inputs[-1] + 0.1
    assert np.max(np.abs(model.rollout(x0, other, NP)[:, 0]
                         - model.rollout(x0, inputs, NP)[:, 0])) > 1e-6
    # The states of a shorter horizon are the first ones of the longer.
    np.testing.assert_allclose(model.rollout(x0, inputs, 7), model.rollout(x0, inputs, NP)[:7],
                               rtol=1e-14, atol=1e-14)
    # One step is f_d applied once.
    np.testing.assert_allclose(model.rollout(x0, inputs, 1)[0], model.step(x0, inputs[0]),
                               rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("theta, p_a", [(0.05, 5.0e6), (-0.15, 1.0e6), (0.25, 8.0e6)])
def test_closed_valve_at_holding_pressures_predicts_no_motion(theta, p_a):
    """With the plant's exact (closed) deadband the oil is locked in and gravity is balanced:
    nothing moves."""
    x0 = _holding_state(theta, p_a)
    states = _model(CLOSED_DEADBAND).rollout(x0, np.zeros(NC), NP)
    assert np.max(np.abs(states[:, 0] - theta)) < 1e-9
    assert np.max(np.abs(states[:, 1])) < 1e-8
    np.testing.assert_allclose(states[:, 2:4], np.tile(x0[2:4], (NP, 1)), rtol=1e-9)
    np.testing.assert_array_equal(states[:, 4:], 0.0)


def test_default_smoothing_deadband_leak_is_bounded():
    """The default model rounds the deadband's corners, so a centred spool leaks: each path is
    open by at most its corners' rounding gaps at x_v = 0. The blade then creeps by at most the
    leak flow over the piston area, mapped through the moment arm, over the horizon."""
    theta, p_a = 0.05, 5.0e6
    x0 = _holding_state(theta, p_a)
    states = _model().rollout(x0, np.zeros(NC), NP)
    valve, cyl, w = P.valve, P.cylinder, DEFAULT_SMOOTHING.opening_smoothing
    p_b = x0[3] * MPA
    kv = valve.flow_coefficient_m3_s_sqrt_pa
    leak_a = kv * (_opening_error_bound(valve.table_pa, 0.0, w)
                   * np.sqrt(cyl.supply_pressure_pa - p_a)
                   + _opening_error_bound(valve.table_at, 0.0, w)
                   * np.sqrt(p_a - cyl.return_pressure_pa))
    leak_b = kv * (_opening_error_bound(valve.table_pb, 0.0, w)
                   * np.sqrt(cyl.supply_pressure_pa - p_b)
                   + _opening_error_bound(valve.table_bt, 0.0, w)
                   * np.sqrt(p_b - cyl.return_pressure_pa))
    piston_speed = max(leak_a / cyl.area_a_m2, leak_b / cyl.area_b_m2) / cyl.count
    creep_bound = piston_speed / abs(physics.moment_arm(P.arm, theta)) * NP * TS
    assert np.max(np.abs(states[:, 0] - theta)) < creep_bound
    assert creep_bound < 2e-4  # 0.7 mm at the edge over the horizon: a small leak


def _into_the_end_stop(end):
    """From 0.01 rad short of a stroke end, the valve fully open towards it: (x0, inputs, the
    joint angle at that end, the accurate rollout at 100 RK4 substeps)."""
    lo, hi = physics.joint_range(P.arm, P.cylinder)
    theta0, u, limit = (hi - 0.01, -1.0, hi) if end == "full retraction" else (lo + 0.01, 1.0,
                                                                                lo)
    x0, inputs = _holding_state(theta0), np.full(NC, u)
    return x0, inputs, limit, _model(substeps=100).rollout(x0, inputs, NP)


@pytest.mark.parametrize("end", ["full retraction", "full extension"])
def test_accurate_rollout_into_the_end_stop_rests_on_it(end):
    """The set-up of the known limit below: at 100 substeps the rollout stays finite, runs into
    the stop and rests on it within 1e-3 rad."""
    _, _, limit, accurate = _into_the_end_stop(end)
    assert np.all(np.isfinite(accurate))
    assert abs(accurate[-1, 0] - limit) < 1e-3


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow of the diverging rollout
@stroke_end_stall
@pytest.mark.parametrize("end", ["full retraction", "full extension"])
def test_rollout_into_the_end_stop_stays_bounded(end):
    """The limit itself: the controller's 6 substeps follow the accurate rollout (its set-up is
    the test above)."""
    x0, inputs, _, accurate = _into_the_end_stop(end)
    states = _model().rollout(x0, inputs, NP)
    assert np.all(np.isfinite(states))
    assert np.max(np.abs(states[:, 0] - accurate[:, 0])) < 1e-3


@pytest.mark.parametrize("name, x0, inputs", SENSITIVITY_CASES,
                         ids=[c[0] for c in SENSITIVITY_CASES])
def test_compiled_and_numpy_rollouts_agree(name, x0, inputs):
    """Issue 4: the numba-compiled rollout and the numpy one (the same functions) agree in value
    and sensitivity to 1e-9 relative, with a load torque and a body pitch in the model too."""
    results = []
    for backend in ("numpy", "numba"):
        model = make_prediction_model(P, TS, _settings(backend))
        results.append(model.rollout_with_sensitivity(x0, inputs, NP, 3.0e4, -0.04))
    (values_np, sens_np), (values_nb, sens_nb) = results
    # The compiled value-only rollout (no sensitivities) gives the same states.
    compiled = make_prediction_model(P, TS, _settings("numba"))
    np.testing.assert_allclose(compiled.rollout(x0, inputs, NP, 3.0e4, -0.04), values_nb,
                               rtol=1e-12, atol=1e-12)
    value_scale = np.max(np.abs(values_np), axis=0)
    sens_scale = np.max(np.abs(sens_np), axis=(0, 2))
    assert np.all(np.max(np.abs(values_nb - values_np), axis=0) <= 1e-9 * value_scale)
    assert np.all(np.max(np.abs(sens_nb - sens_np), axis=(0, 2)) <= 1e-9 * sens_scale)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("name, x0, inputs", SENSITIVITY_CASES,
                         ids=[c[0] for c in SENSITIVITY_CASES])
def test_state_sensitivities_equal_finite_differences(name, x0, inputs, backend):
    """d x_k / d x0 (the real-time iteration's preparation phase) against Richardson-extrapolated
    central differences of the numpy rollout in each state, with a load torque and a pitch;
    the input sensitivities of the same call equal `rollout_with_sensitivity`'s."""
    model = _model()
    tau_ext, pitch = 3.0e4, -0.04
    tested = make_prediction_model(P, TS, _settings(backend))
    states, input_sens, state_sens = tested.rollout_with_state_sensitivity(
        x0, inputs, NP, tau_ext, pitch)
    assert state_sens.shape == (NP, 6, 6)
    expected_states, expected_input_sens = tested.rollout_with_sensitivity(
        x0, inputs, NP, tau_ext, pitch)
    np.testing.assert_array_equal(states, expected_states)
    np.testing.assert_array_equal(input_sens, expected_input_sens)

    def central(i, h):
        e = np.zeros(6)
        e[i] = h * max(abs(x0[i]), 1e-2)  # relative steps: the states' scales differ
        return (model.rollout(x0 + e, inputs, NP, tau_ext, pitch)
                - model.rollout(x0 - e, inputs, NP, tau_ext, pitch)) / (2 * e[i])

    expected = np.stack([(4.0 * central(i, 1e-5) - central(i, 2e-5)) / 3.0 for i in range(6)],
                        axis=-1)
    scale = np.max(np.abs(expected), axis=(0, 2))
    relative = np.max(np.abs(state_sens - expected), axis=(0, 2)) / scale
    assert np.all(relative < 1e-6), relative


@pytest.mark.parametrize("name, x0, inputs", SENSITIVITY_CASES,
                         ids=[c[0] for c in SENSITIVITY_CASES])
def test_lumped_jacobian_equals_the_complex_step_jacobian(name, x0, inputs):
    """The analytic Jacobian the compiled sensitivities use, against the complex-step
    derivative of lumped_dynamics itself (an independent method), with load and pitch."""
    from dozer_drake.model.prediction import lumped_dynamics, lumped_jacobian

    constants = _model().constants
    u, tau, pitch = float(inputs[0]), 2.0e4, -0.03
    jac = np.zeros((6, 7))
    rates = lumped_jacobian(constants, *x0, u, tau, pitch, jac)
    np.testing.assert_allclose(rates, lumped_dynamics(constants, *x0, u, tau, pitch), rtol=1e-14)
    expected = np.zeros((6, 7))
    for j in range(7):
        point = np.array([*x0, u], dtype=complex)
        point[j] += 1e-30j
        expected[:, j] = np.array(lumped_dynamics(constants, *point[:6], point[6], tau,
                                                  pitch)).imag / 1e-30
    scale = np.max(np.abs(expected), axis=1, keepdims=True)
    assert np.all(np.abs(jac - expected) <= 1e-12 * scale + 1e-300)


# --- The compiled model: what it compiles and where it caches --------------------------------


def _global_names(function):
    """The global names `function`'s code reads (nested code, such as comprehensions, too)."""
    names, codes = set(), [function.__code__]
    while codes:
        code = codes.pop()
        names |= set(code.co_names)
        codes += [c for c in code.co_consts if inspect.iscode(c)]
    return names


def _reached(function):
    """The functions (plain or compiled) that `function` calls by name, and theirs,
    transitively, each looked up where it is called: {name: the function or dispatcher}."""
    import numba

    seen, pending = {}, [function]
    while pending:
        caller = pending.pop()
        for name in _global_names(caller):
            value = caller.__globals__.get(name)
            if isinstance(value, numba.core.dispatcher.Dispatcher) or inspect.isfunction(value):
                if name not in seen:
                    seen[name] = value
                    pending.append(getattr(value, "py_func", value))
    return seen


def test_compiled_namespace_holds_every_function_of_physics_and_prediction():
    """Nothing is hand-listed: every function defined in physics.py and prediction.py (read from
    their source) has a compiled twin, every function the Jacobian and the RK4 step call does,
    and the compiled kernel reaches compiled code only; the parameter namedtuples carry every
    property."""
    import ast

    import numba

    from dozer_drake.model import compiled, prediction

    namespace = compiled._NAMESPACE
    for module in (physics, prediction, plant_rates):
        tree = ast.parse(inspect.getsource(module))
        defined = {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
        assert defined <= set(namespace), defined - set(namespace)
    reached = {**_reached(prediction.lumped_jacobian), **_reached(prediction.etd_rk4_sample)}
    assert {"valve_flows_partials", "_rounded_ramp_slope", "lumped_rates", "_etd_combine", "phi_functions"} <= set(
        reached)
    for name in reached:
        assert isinstance(namespace[name], numba.core.dispatcher.Dispatcher), name
    # numba compiles lazily: a twin that compiled code never calls is never compiled (here one
    # that numba could not compile, and one that only numpy code calls).
    compiled.CompiledRollout(P, DEFAULT_SMOOTHING)
    assert not namespace["substep_study"].signatures
    assert not namespace["hydraulic_stiffness"].signatures
    kernel = _reached(compiled._rollout_forward.py_func)
    assert {"_stage", "_lumped_jacobian", "chamber_pressure_rates_partials"} <= set(kernel)
    for name, value in kernel.items():
        assert isinstance(value, numba.core.dispatcher.Dispatcher), name
    for cls, values in compiled._VALUES.items():
        properties = {name for name, value in inspect.getmembers(cls)
                      if isinstance(value, property)}
        assert properties <= set(values._fields), (cls, properties - set(values._fields))


_CACHE_PROBE = """
import json
import numba
before = numba.config.CACHE_DIR
from dozer_drake.model import compiled
from dozer_drake.model.backends import make_prediction_model
from dozer_drake.nmpc_settings import PredictionModelSettings
from dozer_drake.parameters import MachineParams
make_prediction_model(MachineParams(), 0.04, PredictionModelSettings(backend="numba"))
stats = compiled._rollout_forward.stats
print(json.dumps({"folder": str(compiled.CACHE_FOLDER), "digest": compiled.source_digest(),
                  "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values()),
                  "cache_dir_kept": numba.config.CACHE_DIR == before}))
"""


def test_compiled_cache_lives_in_the_user_cache_folder_keyed_by_the_sources(tmp_path):
    """With DOZER_DRAKE_CACHE_DIR set, numba's cache files land in <it>/<digest of the sources>/,
    none in the package; a second process loads the kernel from there without compiling, and
    numba's global cache setting is left as it was."""
    import json
    import os
    import subprocess
    import sys
    import time

    import dozer_drake

    package = Path(dozer_drake.__file__).parent
    start = time.time()
    environment = {**os.environ, "DOZER_DRAKE_CACHE_DIR": str(tmp_path),
                   "PYTHONPATH": os.pathsep.join([str(package.parent),
                                                  os.environ.get("PYTHONPATH", "")])}
    runs = [json.loads(subprocess.run([sys.executable, "-c", _CACHE_PROBE], env=environment,
                                      cwd=package.parent, check=True, capture_output=True,
                                      text=True).stdout)
            for _ in range(2)]
    first, second = runs
    assert Path(first["folder"]) == tmp_path / first["digest"]
    assert first["misses"] == 1 and first["hits"] == 0
    assert second["misses"] == 0 and second["hits"] == 1
    assert first["cache_dir_kept"] and second["cache_dir_kept"]
    cached = list(tmp_path.rglob("*.nbi"))
    assert any("_rollout_forward" in f.name for f in cached)
    assert all(f.is_relative_to(tmp_path / first["digest"]) for f in cached)
    written = [f for f in package.rglob("*.nb[ic]") if f.stat().st_mtime >= start]
    assert written == []


def test_cache_folder_defaults(monkeypatch, tmp_path):
    from dozer_drake.model import compiled

    digest = compiled.source_digest()
    monkeypatch.delenv("DOZER_DRAKE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compiled.cache_folder() == tmp_path / "dozer_drake" / digest
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert compiled.cache_folder() == Path.home() / ".cache" / "dozer_drake" / digest


def test_cache_folder_changes_with_any_source(tmp_path):
    """The digest covers the sources the kernels are compiled from: a copy of the package with
    one edited physics line caches elsewhere."""
    import os
    import shutil
    import subprocess
    import sys

    import dozer_drake
    from dozer_drake.model import compiled

    copy = tmp_path / "copy" / "dozer_drake"
    shutil.copytree(Path(dozer_drake.__file__).parent, copy,
                    ignore=shutil.ignore_patterns("__pycache__"))
    physics_file = copy / "model" / "physics.py"
    physics_file.write_text(physics_file.read_text() + "\n# edited\n")
    environment = {**os.environ, "DOZER_DRAKE_CACHE_DIR": str(tmp_path / "cache"),
                   "PYTHONPATH": str(copy.parent)}
    folder = subprocess.run(
        [sys.executable, "-c", "from dozer_drake.model import compiled; "
                               "print(compiled.CACHE_FOLDER)"],
        env=environment, cwd=copy.parent, check=True, capture_output=True,
        text=True).stdout.strip()
    assert Path(folder).parent == tmp_path / "cache"
    assert Path(folder).name != compiled.source_digest()


# --- No oil that the plant does not have (issue 12) ---------------------------------------


def test_limit_valves_pass_no_flow_between_return_and_relief():
    """The model's make-up and relief valves are exactly closed beyond half their rounding
    width from their cracking pressures (their rounding once leaked 0.35 L/min at 1 MPa)."""
    cylinder, width = P.cylinder, SETTINGS.limit_valve_smoothing_pa
    pressures = np.linspace(cylinder.return_pressure_pa + 0.5 * width,
                            cylinder.relief_pressure_pa - 0.5 * width, 2001)
    assert np.all(physics.limit_valve_flow(cylinder, pressures, width) == 0.0)
    # And it still opens as the plant's does past the corner.
    below = cylinder.return_pressure_pa - 0.5 * width - 0.05e6
    assert physics.limit_valve_flow(cylinder, below, width) == pytest.approx(
        physics.limit_valve_flow(cylinder, below), rel=1e-12)


def _opening_tail(table, width):
    """Upper bound of the rounded table's opening at a closed spool (x_v = 0), by hand: a
    corner at s_i > 0 rounded by (a + sqrt(a^2 + w^2)) / 2 is (sqrt(s_i^2 + w^2) - s_i) / 2 <=
    w^2 / (4 s_i) there, times its slope change c_i; the corners that lower the slope (c_i < 0)
    only take some of it away."""
    knots, changes = physics.opening_corners(table)
    return float(sum(c * width**2 / (4.0 * s) for s, c in zip(knots, changes, strict=True)
                     if s > 0 and c > 0))


def test_model_at_rest_with_the_valve_centred_holds_its_pressures():
    """At rest at the default start (theta = 0, p_a = 1 MPa, p_b holding the blade), valve
    centred: with the make-up and relief valves exactly closed the only flow left in the model
    would be the opening rounding's tail, bounded by hand (`_opening_tail`, under 1 MPa/s), and
    the blade's predicted drift over the horizon would stay below 10 um at the edge (the
    make-up valve's leak gives 154 um)."""
    theta, p_a_pa = 0.0, 1.0e6
    cylinder, valve, width = P.cylinder, P.valve, SETTINGS.opening_smoothing
    p_a, p_b = physics.holding_pressures(P.arm, cylinder, theta, p_a_pa)
    model = PredictionModel(P, TS, SETTINGS.substeps, ModelSmoothing(
        SETTINGS.friction_smoothing_m_s, width, SETTINGS.limit_valve_smoothing_pa))
    x0 = np.array([theta, 0.0, p_a / 1e6, p_b / 1e6, 0.0, 0.0])
    rates = model.dynamics(x0, 0.0)
    kv = valve.flow_coefficient_m3_s_sqrt_pa
    v_a, v_b = physics.chamber_volumes(cylinder, physics.piston_position(P.arm, cylinder, theta))
    ps, pr = cylinder.supply_pressure_pa, cylinder.return_pressure_pa
    leak_a = kv * (_opening_tail(valve.table_pa, width) * np.sqrt(abs(ps - p_a))
                   + _opening_tail(valve.table_at, width) * np.sqrt(p_a - pr))
    leak_b = kv * (_opening_tail(valve.table_pb, width) * np.sqrt(abs(ps - p_b))
                   + _opening_tail(valve.table_bt, width) * np.sqrt(p_b - pr))
    bound_a = cylinder.bulk_modulus_pa / v_a * leak_a / cylinder.count / 1e6  # MPa/s
    bound_b = cylinder.bulk_modulus_pa / v_b * leak_b / cylinder.count / 1e6
    assert abs(rates[2]) <= 1.001 * bound_a and abs(rates[3]) <= 1.001 * bound_b
    assert max(bound_a, bound_b) < 1.0
    theta_end = model.rollout(x0, np.zeros(NC), NP)[-1, 0]
    edge_radius = np.hypot(*P.arm.edge_position_in_arm_m)
    assert abs(theta_end - theta) * edge_radius < 10e-6
