"""The valve's flow gain as the controller estimates it (offset-free NMPC for a flow mismatch).

The valve's rated flow Q_N (eqs. 5-8: Q = K_v eps sqrt(dp), K_v = Q_N / sqrt(dp_N)) is known
to a valve's tolerance and the oil's temperature, +-10 % in the `realistic` and `sensing`
studies. The load observer cannot see it: it is a flow error, not a torque. A model whose flow
is k times too small plans openings that move the cylinder k times faster than it predicts, and
on a ramp the NMPC's feedback settles where its correction balances that (the `sensing`
study's stationary scenario: the model's rated flow at 0.9 or 1.1 of the plant's took the
control's own share from 1.54 to 2.50 and 2.10 mm; no other factor of the study moved it by
more than 0.1 mm).

The estimate: the continuity equations (9)-(10) give, from the measured motion and the
measured pressures' rates, the valve flows the chambers received (`received_valve_flows`,
the equations themselves solved for the flow: they are affine in it); the model's valve gives
the flows it predicts at the same spool position and pressures (`predicted_valve_flows`).
Per chamber, y = k phi for a valve k times the model's (y received, phi predicted), over the
chambers whose limit valves are closed (`usable_chamber`). k is the least-squares ratio with
exponential forgetting and a prior at 1 (`regression_step`, `gain_estimate`): where the valve
is closed (phi = 0) the estimate holds.

Pure functions; `dozer_drake.systems.flow_gain_observer.FlowGainObserver` runs them, and
`with_flow_gain` gives the prediction model's constants the estimate.
"""

from __future__ import annotations

import dataclasses
import math

from dozer_drake.model import physics


def scaled_valve(valve, gain: float):
    """The valve (a ValveParams, or the compiled model's namedtuple of its fields) with its
    rated flow, and so its flow coefficient K_v, times `gain`."""
    if dataclasses.is_dataclass(valve):
        return dataclasses.replace(valve, rated_flow_m3_s=valve.rated_flow_m3_s * gain)
    return valve._replace(rated_flow_m3_s=valve.rated_flow_m3_s * gain,
                          flow_coefficient_m3_s_sqrt_pa=valve.flow_coefficient_m3_s_sqrt_pa * gain)


def with_flow_gain(constants, gain: float):
    """The prediction model's constants (`prediction.ModelConstants`) with the valve's flow
    times `gain` (the same object for gain 1: the paper's model untouched)."""
    if gain == 1.0:
        return constants
    return constants._replace(valve=scaled_valve(constants.valve, gain))


def received_valve_flows(arm, cylinder, theta, theta_dot, p_a, p_b, p_a_rate, p_b_rate,
                         limit_smoothing_pa):
    """The total valve flows (Q_a, Q_b) into chambers A and B (m^3/s) that eqs. (9)-(10) need
    for the joint's motion and the chambers' pressure rates (Pa/s): the equations are affine in
    the flows, so Q = (dp/dt - rate at Q = 0) / (d rate / dQ). limit_smoothing_pa (> 0): the
    make-up and relief valves' corner, as the prediction model's. NaN for a chamber held by the
    cavitation clip (its rate says nothing of its flow)."""
    x = physics.piston_position(arm, cylinder, theta)
    x_dot = physics.moment_arm(arm, theta) * theta_dot
    rate_a, rate_b, partials_a, partials_b = physics.chamber_pressure_rates_partials(
        cylinder, 0.0, 0.0, x, x_dot, p_a, p_b, limit_smoothing_pa)
    gain_a, gain_b = partials_a[0], partials_b[0]
    return (((p_a_rate - rate_a) / gain_a) if gain_a != 0 else math.nan,
            ((p_b_rate - rate_b) / gain_b) if gain_b != 0 else math.nan)


def predicted_valve_flows(valve, cylinder, x_v, p_a, p_b):
    """The flows (Q_a, Q_b) the model's valve passes at spool position x_v and chamber
    pressures p_a, p_b (eqs. 5-8, the exact opening tables)."""
    return physics.valve_flows(valve, cylinder, physics.path_openings(valve, x_v), p_a, p_b)


def usable_chamber(cylinder, p, margin_pa: float) -> bool:
    """Whether a chamber at pressure p (Pa) says what its valve path passed: farther than
    margin_pa from the return (make-up) and relief pressures, where neither limit valve
    passes oil (near them, e.g. chamber A at the make-up valve while the load lowers the
    blade, the model's and the plant's limit valves and the sensor's offset decide its rate)."""
    return (p - cylinder.return_pressure_pa > margin_pa
            and cylinder.relief_pressure_pa - p > margin_pa)


def regression_step(sum_phi_phi: float, sum_phi_y: float, phis, ys, decay: float,
                    period_s: float) -> tuple[float, float]:
    """One sample of the forgetting least squares of y_i = k phi_i over the chambers given:
    S_pp <- decay S_pp + h sum phi_i^2, S_py <- decay S_py + h sum phi_i y_i (decay =
    exp(-h / T) forgets with time constant T)."""
    return (decay * sum_phi_phi + period_s * sum(phi * phi for phi in phis),
            decay * sum_phi_y + period_s * sum(phi * y for phi, y in zip(phis, ys, strict=True)))


def gain_estimate(sum_phi_phi: float, sum_phi_y: float, prior_weight: float, low: float,
                  high: float) -> float:
    """k = (S_py + w) / (S_pp + w), clipped to [low, high]: the least-squares ratio with a
    prior k = 1 worth w (m^6/s); 1 before any flow."""
    return min(max((sum_phi_y + prior_weight) / (sum_phi_phi + prior_weight), low), high)
