"""The NMPC's prediction model f_d (paper eqs. 13-14): the lumped model of eqs. (1)-(12).

Built only from `dozer_drake.model.physics`, the same functions the plant systems call, with the
model's own parameter copy. State x = [theta1 (rad), theta1_dot (rad/s), p_a (MPa), p_b (MPa),
x_v, x_v_dot (1/s)] (eq. 14, pressures scaled to MPa for conditioning), input u in [-1, 1].

Discretisation: `substeps` steps per sample Ts, the input held over the sample, of an
exponential RK4 (ETD-RK4, Cox and Matthews 2002: `etd_rk4_step`). The make-up and relief
valves relax a chamber's pressure towards the return or relief pressure at lambda = beta G / V,
up to 8000 1/s with the make-up valve open into the dead volume: 53 per substep at Ts / 6, far
beyond classic RK4's stability (2.78), so RK4 diverged or returned wrong sensitivities while the
blade was lowered fast. The step splits each chamber's pressure equation into that relaxation,
-lambda p (lambda frozen at the step's start, `limit_relaxation`; only its stiff part,
`stiff_part`), integrated exactly, and the rest, integrated by RK4-like stages. Where both
limit valves are closed (lambda = 0) it is the classic RK4, component by component.

Smooth approximations (model only; the plant keeps the exact forms):
- sign(x_dot) in the friction (eq. 12) -> tanh(x_dot / friction_velocity_m_s);
- the piecewise-linear opening tables (Fig. 3) -> corners rounded over `opening_smoothing` of
  spool travel (`smooth_opening`, square-root rounding). The rounding is kept on purpose where
  the table is flat: its tail gives the deadband a small slope, so that the cost's gradient
  does not vanish when the whole plan sits inside the deadband (with the tables exact, SNOPT
  stays at a closed valve whatever the reference does; with only the return paths exact it
  converges much more slowly from a closed valve). The price is a leak: at distance d from a
  corner of slope change c the opening is up to c w^2 / (4 d) too large (1.5e-4 at the
  centre of the 10 % return deadband), bounded by hand in tests/test_prediction.py;
- the make-up and relief valves' cracking corners -> rounded over `limit_valve_smoothing_pa`
  (`_rounded_ramp`, a C2 quartic), exact beyond half that width: between the return and relief
  pressures the model's limit valves pass no oil, as the plant's do. (The square-root rounding
  used there before had a 1/|a| tail: about 0.35 L/min of make-up flow at 1 MPa, 0.15 mm of
  predicted edge drift over a horizon at rest; issue 12.) The default width, 0.2 MPa, keeps
  the valves exact above 0.4 MPa (the default start's chamber A is at 1 MPa). The corner is
  where the make-up valve's stiffness (up to 8000 1/s when open, beyond what RK4 at Ts / 6
  resolves) reaches the solver when the blade is lowered fast: at 0.05 MPa SNOPT stops at its
  iteration limit on a few percent of the loaded solves; at 0.2 MPa none does, but on some of
  those solves SNOPT and IPOPT stop at different points a few percent apart in cost (a 43 um
  difference in the closed loop of tests/test_bench.py); at 0.4 MPa they agree, and the
  shipped scenarios track 0.1 mm worse (stationary 0.45 against 0.36 mm). That was with
  classic RK4; with the exponential step (below, issue 19) the two loops agree at 0.2 MPa;
- sqrt(|dp|) of eq. (8) has the plant's laminar transition already (ValveParams).

Limit of validity: at 6 substeps the discretisation is stable in normal operation (the stiffest
mode, friction's, is about 150 1/s), but not where the piston stalls at an end of its stroke
with the valve open: the nearly empty chamber (dead volume only) then equalises with the supply
through the orifice's laminar region at about 3000 1/s, and RK4 diverges. The joint-range
constraint keeps plans inside the stroke; tests/test_prediction.py records the limit.

Exact gradients: the rollout is evaluated at complex inputs U + i h e_j, one batch row per
decision variable. With h = 1e-30 the imaginary part divided by h is the derivative of the
discrete-time map to machine precision (complex-step differentiation: no subtraction, hence no
truncation or cancellation error). It is forward sensitivity analysis through every RK4 stage
and substep, carried out by the same code that computes the values.

`lumped_dynamics` and `etd_rk4_sample` work on the six state components one by one, so the same
code runs on numpy arrays (a batch of rollouts, here) and, compiled by numba, on scalars
(`dozer_drake.model.compiled`).
"""

from __future__ import annotations

import copy
import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from dozer_drake.model.flow_gain import with_flow_gain
from dozer_drake.parameters import MachineParams
from dozer_drake.units import PA_PER_MPA

# Imported by name so that `dozer_drake.model.compiled` can hand numba the compiled twins.
from dozer_drake.model.physics import (
    chamber_pressure_rates,
    chamber_pressure_rates_partials,
    cylinder_force,
    cylinder_force_partials,
    joint_acceleration,
    joint_acceleration_partials,
    joint_torque,
    joint_torque_partials,
    limit_valve_relaxation_rates,
    limit_valve_relaxation_rates_partials,
    moment_arm,
    moment_arm_slope,
    opening_corners,
    piston_position,
    smooth_opening,
    smooth_opening_and_slope,
    spool_acceleration,
    spool_acceleration_partials,
    valve_flows,
    valve_flows_partials,
)

COMPLEX_STEP = 1.0e-30
STATE_NAMES = ("theta1_rad", "theta1_dot_rad_s", "p_a_mpa", "p_b_mpa", "x_v", "x_v_dot_1_s")


@dataclass(frozen=True)
class ModelSmoothing:
    friction_velocity_m_s: float = 0.005
    """Width of tanh(x_dot / w) replacing sign(x_dot) in eq. (12)."""
    opening_smoothing: float = 0.01
    """Spool travel over which the opening tables' corners are rounded."""
    limit_valve_smoothing_pa: float = 0.2e6
    """Pressure over which the make-up and relief valves' cracking corners are rounded."""


ModelConstants = namedtuple("ModelConstants", [
    "valve", "cylinder", "arm",
    "knots_pa", "changes_pa", "knots_pb", "changes_pb",
    "knots_at", "changes_at", "knots_bt", "changes_bt",
    "friction_velocity_m_s", "opening_smoothing", "limit_valve_smoothing_pa"])
"""Everything `lumped_dynamics` reads: the parameters (dataclasses, or namedtuples with the same
field names for numba), the opening tables as corners, and the smoothing widths."""


def model_constants(params: MachineParams, smoothing: ModelSmoothing, valve=None, cylinder=None,
                    arm=None) -> ModelConstants:
    v = params.valve
    corners = [opening_corners(t) for t in (v.table_pa, v.table_pb, v.table_at,
                                                   v.table_bt)]
    return ModelConstants(
        valve or params.valve, cylinder or params.cylinder, arm or params.arm,
        *[array for pair in corners for array in pair],
        smoothing.friction_velocity_m_s, smoothing.opening_smoothing,
        smoothing.limit_valve_smoothing_pa)


def lumped_dynamics(c, theta, theta_dot, p_a_mpa, p_b_mpa, x_v, x_v_dot, u, tau_ext, pitch):
    """Continuous-time f(x, u) of eqs. (1)-(12), component by component (returns a 6-tuple)."""
    w = c.opening_smoothing
    openings = (smooth_opening(c.knots_pa, c.changes_pa, x_v, w),
                smooth_opening(c.knots_pb, c.changes_pb, -x_v, w),
                smooth_opening(c.knots_at, c.changes_at, -x_v, w),
                smooth_opening(c.knots_bt, c.changes_bt, x_v, w))
    return lumped_rates(c, theta, theta_dot, p_a_mpa, p_b_mpa, x_v, x_v_dot, u, tau_ext, pitch,
                        openings)


def lumped_rates(c, theta, theta_dot, p_a_mpa, p_b_mpa, x_v, x_v_dot, u, tau_ext, pitch,
                 openings):
    """`lumped_dynamics` given the four path openings (eps_PA, eps_PB, eps_AT, eps_BT) at x_v,
    so that `lumped_jacobian` computes them only once, with their slopes."""
    valve, cyl, arm = c.valve, c.cylinder, c.arm
    p_a, p_b = p_a_mpa * PA_PER_MPA, p_b_mpa * PA_PER_MPA
    piston = piston_position(arm, cyl, theta)
    piston_dot = moment_arm(arm, theta) * theta_dot
    q_a, q_b = valve_flows(valve, cyl, openings, p_a, p_b)
    dp_a, dp_b = chamber_pressure_rates(cyl, q_a, q_b, piston, piston_dot, p_a, p_b,
                                                c.limit_valve_smoothing_pa)
    force = cylinder_force(cyl, p_a, p_b, piston, piston_dot, c.friction_velocity_m_s)
    tau = joint_torque(arm, cyl, theta, force)
    theta_ddot = joint_acceleration(arm, tau, theta, tau_ext, pitch)
    x_v_ddot = spool_acceleration(valve, x_v, x_v_dot, u)
    return (theta_dot, theta_ddot, dp_a / PA_PER_MPA, dp_b / PA_PER_MPA, x_v_dot, x_v_ddot)


def lumped_jacobian(c, theta, theta_dot, p_a_mpa, p_b_mpa, x_v, x_v_dot, u, tau_ext, pitch,
                    jac):
    """The partial derivatives of `lumped_dynamics`: jac[i, j] = d f_i / d x_j for the six states
    and jac[i, 6] = d f_i / d u. Only the chain rule through `lumped_rates` over the physics
    functions' `*_partials` and `*_slope` twins, and the pressures' scaling to MPa. The values
    themselves come from `lumped_rates` (as in `lumped_dynamics`) and are returned."""
    valve, cyl, arm = c.valve, c.cylinder, c.arm
    p_a, p_b = p_a_mpa * PA_PER_MPA, p_b_mpa * PA_PER_MPA
    w = c.opening_smoothing
    # Each opening with its slope d/ds along its own travel s = x_v or -x_v.
    e_pa, de_pa = smooth_opening_and_slope(c.knots_pa, c.changes_pa, x_v, w)
    e_pb, de_pb = smooth_opening_and_slope(c.knots_pb, c.changes_pb, -x_v, w)
    e_at, de_at = smooth_opening_and_slope(c.knots_at, c.changes_at, -x_v, w)
    e_bt, de_bt = smooth_opening_and_slope(c.knots_bt, c.changes_bt, x_v, w)
    openings = (e_pa, e_pb, e_at, e_bt)
    rates = lumped_rates(c, theta, theta_dot, p_a_mpa, p_b_mpa, x_v, x_v_dot, u, tau_ext, pitch,
                         openings)

    # The piston follows theta: x = piston_position(theta), whose slope is the moment arm J,
    # and x_dot = J theta_dot.
    j = moment_arm(arm, theta)
    dx_dot_dtheta = moment_arm_slope(arm, theta) * theta_dot
    piston, piston_dot = piston_position(arm, cyl, theta), j * theta_dot
    q_a, q_b, (qa_pa, qa_epa, qa_eat), (qb_pb, qb_epb, qb_ebt) = valve_flows_partials(
        valve, cyl, openings, p_a, p_b)
    _, _, rate_a, rate_b = chamber_pressure_rates_partials(
        cyl, q_a, q_b, piston, piston_dot, p_a, p_b, c.limit_valve_smoothing_pa)
    force, (f_pa, f_pb, f_x, f_x_dot) = cylinder_force_partials(
        cyl, p_a, p_b, piston, piston_dot, c.friction_velocity_m_s)
    tau, (tau_theta, tau_force) = joint_torque_partials(arm, cyl, theta, force)
    _, (acc_tau, acc_theta) = joint_acceleration_partials(arm, tau, theta, tau_ext, pitch)
    _, spool = spool_acceleration_partials(valve, x_v, x_v_dot, u)

    jac[:, :] = 0.0
    jac[0, 1] = 1.0
    acc_force = acc_tau * tau_force
    jac[1, 0] = (acc_tau * tau_theta + acc_theta
                 + acc_force * _through_piston(f_x, f_x_dot, j, dx_dot_dtheta))
    jac[1, 1] = acc_force * f_x_dot * j
    jac[1, 2] = acc_force * f_pa * PA_PER_MPA
    jac[1, 3] = acc_force * f_pb * PA_PER_MPA
    _pressure_row(jac, 2, rate_a, qa_pa, qa_epa * de_pa - qa_eat * de_at, j, dx_dot_dtheta)
    _pressure_row(jac, 3, rate_b, qb_pb, qb_ebt * de_bt - qb_epb * de_pb, j, dx_dot_dtheta)
    jac[4, 5] = 1.0
    jac[5, 4], jac[5, 5], jac[5, 6] = spool
    return rates


def _through_piston(d_x, d_x_dot, j, dx_dot_dtheta):
    """d/dtheta of a function of the piston's position x(theta) and velocity J(theta) theta_dot,
    from its partials d/dx and d/dx_dot (dx/dtheta = J)."""
    return d_x * j + d_x_dot * dx_dot_dtheta


def _pressure_row(jac, state, rate_partials, flow_dp, flow_dx_v, j, dx_dot_dtheta):
    """Row `state` (2: p_a, 3: p_b) of `lumped_jacobian` from the chamber's rate partials
    (d/dq, d/dx, d/dx_dot, d/dp of `chamber_pressure_rates_partials`) and its valve flow's
    d/dp and d/dx_v: rates in MPa/s of states in MPa (the two scalings cancel on the diagonal)."""
    rate_q, rate_x, rate_x_dot, rate_p = rate_partials
    jac[state, 0] = _through_piston(rate_x, rate_x_dot, j, dx_dot_dtheta) / PA_PER_MPA
    jac[state, 1] = rate_x_dot * j / PA_PER_MPA
    jac[state, state] = rate_q * flow_dp + rate_p
    jac[state, 4] = rate_q * flow_dx_v / PA_PER_MPA


STIFF_SCALE = 1.0
"""z0 of `stiff_part`: the relaxation per step, lambda h, at which half of it is integrated
exactly and half by the RK4-like stages."""


def stiff_part(lam, step):
    """The part of a relaxation rate lambda (1/s) that the step integrates exactly:
    lambda q / (q + z0^2) with q = (lambda h)^2, z0 = STIFF_SCALE. Where lambda h is small the
    step stays the classic RK4 (more accurate than the frozen exponential while the valve
    opens or closes within the step); where it is large, almost all of lambda is taken out, and
    what is left, lambda h z0^2 / (q + z0^2) <= z0 / 2, is well inside RK4's stability
    (lambda h <= 2.78)."""
    q = (lam * step) * (lam * step)
    return lam * q / (q + STIFF_SCALE * STIFF_SCALE)


def stiff_part_slope(lam, step):
    """d/d lambda of `stiff_part`: q (q + 3 z0^2) / (q + z0^2)^2."""
    q = (lam * step) * (lam * step)
    c = STIFF_SCALE * STIFF_SCALE
    return q * (q + 3.0 * c) / ((q + c) * (q + c))


def limit_relaxation(c, theta, p_a_mpa, p_b_mpa, step):
    """The stiff parts (`stiff_part`) of the limit valves' relaxation rates, (lambda_a,
    lambda_b) in 1/s, at a model state, for a step of `step` s
    (`physics.limit_valve_relaxation_rates`)."""
    lam_a, lam_b = limit_valve_relaxation_rates(
        c.cylinder, piston_position(c.arm, c.cylinder, theta), p_a_mpa * PA_PER_MPA,
        p_b_mpa * PA_PER_MPA, c.limit_valve_smoothing_pa)
    return stiff_part(lam_a, step), stiff_part(lam_b, step)


def limit_relaxation_partials(c, theta, p_a_mpa, p_b_mpa, step):
    """`limit_relaxation`: lambda_a, lambda_b, (d/dtheta, d/dp_a) of lambda_a and
    (d/dtheta, d/dp_b) of lambda_b, pressures in MPa."""
    lam_a, lam_b, (a_x, a_p), (b_x, b_p) = limit_valve_relaxation_rates_partials(
        c.cylinder, piston_position(c.arm, c.cylinder, theta), p_a_mpa * PA_PER_MPA,
        p_b_mpa * PA_PER_MPA, c.limit_valve_smoothing_pa)
    j = moment_arm(c.arm, theta)
    slope_a, slope_b = stiff_part_slope(lam_a, step), stiff_part_slope(lam_b, step)
    return (stiff_part(lam_a, step), stiff_part(lam_b, step),
            (slope_a * a_x * j, slope_a * a_p * PA_PER_MPA),
            (slope_b * b_x * j, slope_b * b_p * PA_PER_MPA))


_INVERSE_FACTORIAL_18 = 1.0 / 6402373705728000.0
"""1 / 18!, the last coefficient of `phi_functions`' series."""


def phi_functions(z):
    """phi_1..phi_4 of the exponential integrators, phi_k(z) = sum_n z^n / (n + k)!
    (phi_1 = (e^z - 1) / z, phi_(k+1) = (phi_k - 1/k!) / z), for z <= 0. For |z| < 1: phi_4 by
    its series (15 terms, truncation below 1e-17), then phi_3, phi_2, phi_1 by the recurrence
    phi_k = z phi_(k+1) + 1/k!, which does not amplify errors there; beyond, each by its
    closed form (cancellation below 1e-14 at |z| = 1, none far out, where the recurrence would
    amplify). Analytic in z on either side (complex-step safe); the closed forms are
    evaluated at a stand-in z = -2 where the series is used, so that z = 0 divides nothing by
    zero."""
    near = (z.real > -1.0) * (z.real < 1.0)
    series = _INVERSE_FACTORIAL_18 + 0.0 * z
    coefficient = _INVERSE_FACTORIAL_18
    for n in range(14, 0, -1):
        coefficient = coefficient * (n + 4)
        series = series * z + coefficient
    near3 = z * series + 1.0 / 6.0
    near2 = z * near3 + 0.5
    far = z * (1.0 - near) - 2.0 * near
    term1 = np.exp(far) - 1.0
    term2 = term1 - far
    term3 = term2 - far * far / 2.0
    term4 = term3 - far * far * far / 6.0
    far2 = far * far
    return (near * (z * near2 + 1.0) + (1.0 - near) * term1 / far,
            near * near2 + (1.0 - near) * term2 / far2,
            near * near3 + (1.0 - near) * term3 / (far2 * far),
            near * series + (1.0 - near) * term4 / (far2 * far2))


def etd_weights(z):
    """The ETD-RK4 coefficients (Cox and Matthews 2002) of one state component whose linear
    part is z / h over a step h: (e^z, e^(z/2), (e^(z/2) - 1) / z, w_1, w_2, w_3), with
    w_1 = phi_1 - 3 phi_2 + 4 phi_3, w_2 = phi_2 - 2 phi_3, w_3 = 4 phi_3 - phi_2. At z = 0
    they are (1, 1, 1/2, 1/6, 1/6, 1/6): the classic RK4."""
    phi1, phi2, phi3, _ = phi_functions(z)
    half1, _, _, _ = phi_functions(0.5 * z)
    half = np.exp(0.5 * z)
    return (half * half, half, 0.5 * half1, phi1 - 3.0 * phi2 + 4.0 * phi3,
            phi2 - 2.0 * phi3, 4.0 * phi3 - phi2)


def etd_weights_slope(z):
    """d/dz of each of `etd_weights`, from phi_k' = phi_k - k phi_(k+1)."""
    phi1, phi2, phi3, phi4 = phi_functions(z)
    half1, half2, _, _ = phi_functions(0.5 * z)
    half = np.exp(0.5 * z)
    return (half * half, 0.5 * half, 0.25 * (half1 - half2),
            phi1 - 4.0 * phi2 + 10.0 * phi3 - 12.0 * phi4, phi2 - 4.0 * phi3 + 6.0 * phi4,
            -phi2 + 6.0 * phi3 - 12.0 * phi4)


def _nonlinear_part(c, y, u, tau_ext, pitch, lam_a, lam_b):
    """N(y) = f(y) + lambda y of the split f = -lambda p + N (lambda on the pressures only)."""
    f = lumped_dynamics(c, y[0], y[1], y[2], y[3], y[4], y[5], u, tau_ext, pitch)
    return (f[0], f[1], f[2] + lam_a * y[2], f[3] + lam_b * y[3], f[4], f[5])


def _etd_half(x, n, step, weights_a, weights_b):
    """x advanced half a step with N(.) = n frozen: e^(z/2) x + h (e^(z/2) - 1) / z n per
    component (x + h/2 n where z = 0)."""
    return (x[0] + 0.5 * step * n[0], x[1] + 0.5 * step * n[1],
            weights_a[1] * x[2] + step * weights_a[2] * n[2],
            weights_b[1] * x[3] + step * weights_b[2] * n[3],
            x[4] + 0.5 * step * n[4], x[5] + 0.5 * step * n[5])


def _etd_third(x, n1, nb, step, weights_a, weights_b):
    """ETD-RK4's third stage e^(z/2) a + h (e^(z/2) - 1) / z (2 N(b) - N(x)), written as
    e^z x + h (e^(z/2) - 1) / z ((e^(z/2) - 1) N(x) + 2 N(b)): x + h N(b) where z = 0."""
    wa, wb = weights_a, weights_b
    return (x[0] + step * nb[0], x[1] + step * nb[1],
            wa[0] * x[2] + step * wa[2] * ((wa[1] - 1.0) * n1[2] + 2.0 * nb[2]),
            wb[0] * x[3] + step * wb[2] * ((wb[1] - 1.0) * n1[3] + 2.0 * nb[3]),
            x[4] + step * nb[4], x[5] + step * nb[5])


def _rk4_weighted(x, step, n1, na, nb, nc, i):
    """Component i of the classic RK4 update x + h/6 (k1 + 2 k2 + 2 k3 + k4)."""
    return x[i] + step / 6.0 * (n1[i] + 2.0 * na[i] + 2.0 * nb[i] + nc[i])


def _etd_weighted(x, step, n1, na, nb, nc, i, w):
    """Component i of ETD-RK4's update e^z x + h (w_1 N(x) + 2 w_2 (N(a) + N(b)) + w_3 N(c))."""
    return w[0] * x[i] + step * (w[3] * n1[i] + 2.0 * w[4] * (na[i] + nb[i]) + w[5] * nc[i])


def _etd_combine(x, step, n1, na, nb, nc, weights_a, weights_b):
    """ETD-RK4's update: the classic RK4's on the components without a linear part."""
    return (_rk4_weighted(x, step, n1, na, nb, nc, 0), _rk4_weighted(x, step, n1, na, nb, nc, 1),
            _etd_weighted(x, step, n1, na, nb, nc, 2, weights_a),
            _etd_weighted(x, step, n1, na, nb, nc, 3, weights_b),
            _rk4_weighted(x, step, n1, na, nb, nc, 4), _rk4_weighted(x, step, n1, na, nb, nc, 5))


def etd_rk4_step(c, x, u, tau_ext, pitch, step):
    """One step of f_d's integrator: ETD-RK4 (Cox and Matthews 2002) with the stiff part of
    the limit valves' relaxation, -lambda p, as the linear part, lambda frozen at the step's
    start (`limit_relaxation`, `stiff_part`), so that the stiff relaxation is integrated
    exactly and the rest, N = f + lambda p, by the RK4-like stages. Where both limit valves
    are closed (lambda = 0) it is the classic RK4."""
    lam_a, lam_b = limit_relaxation(c, x[0], x[2], x[3], step)
    weights_a, weights_b = etd_weights(-lam_a * step), etd_weights(-lam_b * step)
    n1 = _nonlinear_part(c, x, u, tau_ext, pitch, lam_a, lam_b)
    a = _etd_half(x, n1, step, weights_a, weights_b)
    na = _nonlinear_part(c, a, u, tau_ext, pitch, lam_a, lam_b)
    b = _etd_half(x, na, step, weights_a, weights_b)
    nb = _nonlinear_part(c, b, u, tau_ext, pitch, lam_a, lam_b)
    third = _etd_third(x, n1, nb, step, weights_a, weights_b)
    nc = _nonlinear_part(c, third, u, tau_ext, pitch, lam_a, lam_b)
    return _etd_combine(x, step, n1, na, nb, nc, weights_a, weights_b)


def etd_rk4_sample(c, x, u, tau_ext, pitch, step, substeps):
    """f_d: `substeps` steps of `etd_rk4_step` of length `step` with u held; x is a 6-tuple."""
    for _ in range(substeps):
        x = etd_rk4_step(c, x, u, tau_ext, pitch, step)
    return x


class PredictionModel:
    """f_d of eq. (13): x_{k+1} = f_d(x_k, u_k), and rollouts over the horizon.

    Without a `rollout`, `rollout_with_sensitivity` evaluates the batch of complex-step rollouts
    with numpy (backend "numpy"); with one, built for the same parameters and smoothing, it runs
    that instead (`dozer_drake.model.backends.make_prediction_model` builds the numba-compiled
    one, backend "numba": the same functions, compiled).
    """

    def __init__(self, params: MachineParams, sample_time_s: float, substeps: int,
                 smoothing: ModelSmoothing = ModelSmoothing(), rollout=None):
        if not params.valve.laminar_transition_pa > 0:
            raise ValueError(
                f"model.valve.laminar_transition_pa = {params.valve.laminar_transition_pa} is "
                "invalid for the prediction model: accepted a value > 0 (the exact root of eq. 8 "
                "has an infinite slope at zero pressure drop)")
        self.params = params
        self.sample_time_s = float(sample_time_s)
        self.substeps = int(substeps)
        self.smoothing = smoothing
        self.constants = model_constants(params, smoothing)
        self.backend = "numpy" if rollout is None else rollout.backend
        self._compiled = rollout

    @property
    def _step(self) -> float:
        return self.sample_time_s / self.substeps

    def with_flow_gain(self, gain: float) -> "PredictionModel":
        """This model with its valve's flow times `gain` (`model.flow_gain`, the estimated flow
        mismatch), sharing its compiled kernels (their argument types are unchanged); itself
        for gain 1."""
        if gain == 1.0:
            return self
        scaled = copy.copy(self)
        scaled.constants = with_flow_gain(self.constants, gain)
        if self._compiled is not None:
            scaled._compiled = self._compiled.with_flow_gain(gain)
        return scaled

    # tau_ext: the external joint torque of eq. (1), held over the horizon (0 in the paper);
    # pitch: the body pitch in the gravity term (0 in the paper's level-body eq. 1). Both are
    # arguments, not attributes, so that one model serves any number of simulations.
    def dynamics(self, x, u, tau_ext=0.0, pitch=0.0):
        """Continuous-time xdot = f(x, u) for states x of shape (..., 6) (real or complex)."""
        x = np.asarray(x)
        rates = lumped_dynamics(self.constants, *[x[..., i] for i in range(6)], u, tau_ext,
                                pitch)
        return np.stack(np.broadcast_arrays(*rates), axis=-1)

    def step(self, x, u, tau_ext=0.0, pitch=0.0):
        """f_d: one sample Ts of RK4 substeps with the input u held."""
        x = np.asarray(x)
        state = etd_rk4_sample(self.constants, tuple(x[..., i] for i in range(6)), u, tau_ext,
                           pitch, self._step, self.substeps)
        return np.stack(np.broadcast_arrays(*state), axis=-1)

    def advance(self, x0, u: float, duration_s: float, tau_ext=0.0, pitch=0.0) -> np.ndarray:
        """The state `duration_s` after x0 with the input u held: RK4 substeps of equal length,
        none longer than the model's own (the NMPC's prediction over a computation delay)."""
        x0 = np.asarray(x0, dtype=float)
        if duration_s <= 0.0:
            return x0.copy()
        substeps = max(1, math.ceil(duration_s / self._step - 1e-9))
        step = duration_s / substeps
        if self._compiled is not None:
            return self._compiled.rollout(x0, np.array([float(u)]), 1, step, substeps,
                                          float(tau_ext), float(pitch))[0]
        state = etd_rk4_sample(self.constants, tuple(x0), float(u), tau_ext, pitch, step, substeps)
        return np.array(state, dtype=float)

    def rollout(self, x0, inputs, horizon: int, tau_ext=0.0, pitch=0.0):
        """States x_1 .. x_horizon (horizon x 6) from x0 under inputs u_0 .. u_{Nc-1}, the last
        held to the end of the horizon (paper Sec. III). Leading batch dimensions of x0 and
        inputs (..., Nc) broadcast (numpy backend; the compiled one takes a single real x0 and
        input vector, and runs the same functions compiled)."""
        inputs = np.asarray(inputs)
        x = np.asarray(x0)
        if self._compiled is not None and x.ndim == 1 and inputs.ndim == 1 and not (
                np.iscomplexobj(x) or np.iscomplexobj(inputs)):
            return self._compiled.rollout(x, inputs, horizon, self._step, self.substeps,
                                          float(tau_ext), float(pitch))
        states = []
        for k in range(horizon):
            x = self.step(x, inputs[..., min(k, inputs.shape[-1] - 1)], tau_ext, pitch)
            states.append(x)
        return np.stack(states, axis=-2)

    def rollout_with_sensitivity(self, x0, inputs, horizon: int, tau_ext=0.0, pitch=0.0):
        """States (horizon x 6) and their exact derivatives d x_k / d u_j (horizon x 6 x Nc)."""
        inputs = np.asarray(inputs, dtype=float)
        if self._compiled is not None:
            return self._compiled.rollout_with_sensitivity(
                np.asarray(x0, dtype=float), inputs, horizon, self._step, self.substeps,
                float(tau_ext), float(pitch))
        nc = inputs.size
        perturbed = inputs[None, :] + 1j * COMPLEX_STEP * np.eye(nc)
        x0 = np.broadcast_to(np.asarray(x0, dtype=complex), (nc, 6))
        states = self.rollout(x0, perturbed, horizon, tau_ext, pitch)  # nc x horizon x 6
        values = states[0].real
        sensitivity = np.moveaxis(states.imag / COMPLEX_STEP, 0, -1)
        return values, sensitivity

    def rollout_with_state_sensitivity(self, x0, inputs, horizon: int, tau_ext=0.0, pitch=0.0):
        """States (horizon x 6), d x_k / d u_j (horizon x 6 x Nc) and d x_k / d x0
        (horizon x 6 x 6): what the real-time iteration's preparation phase linearises."""
        inputs = np.asarray(inputs, dtype=float)
        x0 = np.asarray(x0, dtype=float)
        if self._compiled is not None:
            return self._compiled.rollout_with_state_sensitivity(
                x0, inputs, horizon, self._step, self.substeps, float(tau_ext), float(pitch))
        values, input_sensitivity = self.rollout_with_sensitivity(x0, inputs, horizon,
                                                                  tau_ext, pitch)
        perturbed = x0[None, :] + 1j * COMPLEX_STEP * np.eye(6)
        batch = np.broadcast_to(inputs.astype(complex), (6, inputs.size))
        states = self.rollout(perturbed, batch, horizon, tau_ext, pitch)  # 6 x horizon x 6
        return values, input_sensitivity, np.moveaxis(states.imag / COMPLEX_STEP, 0, -1)


def model_state(theta, theta_dot, p_a_pa, p_b_pa, x_v, x_v_dot) -> np.ndarray:
    """The prediction model's state vector from measured signals (pressures in Pa)."""
    return np.array([theta, theta_dot, p_a_pa / PA_PER_MPA, p_b_pa / PA_PER_MPA, x_v, x_v_dot])


def substep_study(params: MachineParams, substeps=(3, 4, 6, 8, 12), sample_time_s: float = 0.04,
                  horizon: int = 10, reference_substeps: int = 400,
                  smoothing: ModelSmoothing = ModelSmoothing()) -> list[dict]:
    """The prediction error of f_d against a fine integration (reference_substeps per sample),
    over the horizon, for a few representative plans and states: what the number of substeps
    costs in accuracy."""
    from dozer_drake.model import physics

    cases = []
    for theta, u_plan in ((0.0, [0.3, 0.2, -0.1, 0.0, -0.3]), (0.05, [-0.6, -0.6, -0.4, -0.2, 0.0]),
                          (-0.1, [0.2, 0.4, 0.6, 0.6, 0.6])):
        p_a, p_b = physics.holding_pressures(params.arm, params.cylinder, theta, 1.0e6)
        cases.append((model_state(theta, 0.0, p_a, p_b, 0.0, 0.0), np.array(u_plan)))
    fine = PredictionModel(params, sample_time_s, reference_substeps, smoothing)
    references = [fine.rollout(x0, plan, horizon) for x0, plan in cases]
    rows = []
    for n in substeps:
        model = PredictionModel(params, sample_time_s, n, smoothing)
        errors = np.array([np.abs(model.rollout(x0, plan, horizon) - ref).max(axis=0)
                           for (x0, plan), ref in zip(cases, references, strict=True)]).max(0)
        rows.append({"substeps": n, "theta_error_max_rad": float(errors[0]),
                     "pressure_error_max_mpa": float(max(errors[2], errors[3])),
                     "spool_error_max": float(errors[4])})
    return rows
