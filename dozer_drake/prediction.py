"""The NMPC's prediction model f_d (paper eqs. 13-14): the lumped model of eqs. (1)-(12).

Built only from `dozer_drake.physics`, the same functions the plant systems call, with the
model's own parameter copy. State x = [theta1 (rad), theta1_dot (rad/s), p_a (MPa), p_b (MPa),
x_v, x_v_dot (1/s)] (eq. 14, pressures scaled to MPa for conditioning), input u in [-1, 1].

Discretisation: classic RK4 with `substeps` steps per sample Ts, the input held over the sample.

Smooth approximations (model only; the plant keeps the exact forms):
- sign(x_dot) in the friction (eq. 12) -> tanh(x_dot / friction_velocity_m_s);
- the piecewise-linear opening tables (Fig. 3) -> corners rounded over `opening_smoothing` of
  spool travel (physics.table_opening), which also gives the deadband a small slope, so that the
  cost's gradient does not vanish when the whole plan sits inside the deadband;
- the make-up and relief valves' cracking corners -> softplus over `limit_valve_smoothing_pa`
  (the make-up valve does open in the model: lowering the blade quickly draws chamber A below
  the return pressure);
- sqrt(|dp|) of eq. (8) has the plant's laminar transition already (ValveParams).

Exact gradients: the rollout is evaluated at complex inputs U + i h e_j, one batch row per
decision variable. With h = 1e-30 the imaginary part divided by h is the derivative of the
discrete-time map to machine precision (complex-step differentiation: no subtraction, hence no
truncation or cancellation error). It is forward sensitivity analysis through every RK4 stage
and substep, carried out by the same code that computes the values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dozer_drake import physics
from dozer_drake.parameters import MachineParams

PA_PER_MPA = 1.0e6
COMPLEX_STEP = 1.0e-30
STATE_NAMES = ("theta1_rad", "theta1_dot_rad_s", "p_a_mpa", "p_b_mpa", "x_v", "x_v_dot_1_s")


@dataclass(frozen=True)
class ModelSmoothing:
    friction_velocity_m_s: float = 0.005
    """Width of tanh(x_dot / w) replacing sign(x_dot) in eq. (12)."""
    opening_smoothing: float = 0.02
    """Spool travel over which the opening tables' corners are rounded."""
    limit_valve_smoothing_pa: float = 0.05e6
    """Pressure over which the make-up and relief valves' cracking corners are rounded."""


class PredictionModel:
    """f_d of eq. (13): x_{k+1} = f_d(x_k, u_k), and rollouts over the horizon."""

    def __init__(self, params: MachineParams, sample_time_s: float, substeps: int,
                 smoothing: ModelSmoothing = ModelSmoothing()):
        self.params = params
        self.sample_time_s = float(sample_time_s)
        self.substeps = int(substeps)
        self.smoothing = smoothing
        self._corners = physics.valve_corners(params.valve)
        self.tau_ext_n_m = 0.0
        """External joint torque of eq. (1), constant over the horizon (0 in the paper)."""
        self.body_pitch_rad = 0.0
        """Body pitch used in the gravity term (0 in the paper's eq. 1)."""

    def dynamics(self, x, u):
        """Continuous-time xdot = f(x, u) for states x of shape (..., 6) (real or complex)."""
        p = self.params
        arm, cyl, valve = p.arm, p.cylinder, p.valve
        theta, theta_dot = x[..., 0], x[..., 1]
        p_a, p_b = x[..., 2] * PA_PER_MPA, x[..., 3] * PA_PER_MPA
        x_v, x_v_dot = x[..., 4], x[..., 5]
        openings = physics.path_openings(valve, x_v, self.smoothing.opening_smoothing,
                                         self._corners)
        piston = physics.piston_position(arm, cyl, theta)
        piston_dot = physics.moment_arm(arm, theta) * theta_dot
        q_a, q_b = physics.valve_flows(valve, cyl, openings, p_a, p_b)
        dp_a, dp_b = physics.chamber_pressure_rates(cyl, q_a, q_b, piston, piston_dot, p_a, p_b,
                                                    self.smoothing.limit_valve_smoothing_pa)
        force = physics.cylinder_force(cyl, p_a, p_b, piston, piston_dot,
                                       self.smoothing.friction_velocity_m_s)
        tau = physics.joint_torque(arm, cyl, theta, force)
        theta_ddot = physics.joint_acceleration(arm, tau, theta, self.tau_ext_n_m,
                                                self.body_pitch_rad)
        x_v_ddot = physics.spool_acceleration(valve, x_v, x_v_dot, u)
        return np.stack([theta_dot, theta_ddot, dp_a / PA_PER_MPA, dp_b / PA_PER_MPA, x_v_dot,
                         x_v_ddot], axis=-1)

    def step(self, x, u):
        """f_d: one sample Ts of RK4 substeps with the input u held."""
        h = self.sample_time_s / self.substeps
        for _ in range(self.substeps):
            k1 = self.dynamics(x, u)
            k2 = self.dynamics(x + 0.5 * h * k1, u)
            k3 = self.dynamics(x + 0.5 * h * k2, u)
            k4 = self.dynamics(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def rollout(self, x0, inputs, horizon: int):
        """States x_1 .. x_horizon (horizon x 6) from x0 under inputs u_0 .. u_{Nc-1}, the last
        held to the end of the horizon (paper Sec. III). Leading batch dimensions of x0 and
        inputs (..., Nc) broadcast."""
        inputs = np.asarray(inputs)
        x = np.asarray(x0)
        states = []
        for k in range(horizon):
            x = self.step(x, inputs[..., min(k, inputs.shape[-1] - 1)])
            states.append(x)
        return np.stack(states, axis=-2)

    def rollout_with_sensitivity(self, x0, inputs, horizon: int):
        """States (horizon x 6) and their exact derivatives d x_k / d u_j (horizon x 6 x Nc)."""
        inputs = np.asarray(inputs, dtype=float)
        nc = inputs.size
        perturbed = inputs[None, :] + 1j * COMPLEX_STEP * np.eye(nc)
        x0 = np.broadcast_to(np.asarray(x0, dtype=complex), (nc, 6))
        states = self.rollout(x0, perturbed, horizon)  # nc x horizon x 6
        values = states[0].real
        sensitivity = np.moveaxis(states.imag / COMPLEX_STEP, 0, -1)
        return values, sensitivity


def model_state(theta, theta_dot, p_a_pa, p_b_pa, x_v, x_v_dot) -> np.ndarray:
    """The prediction model's state vector from measured signals (pressures in Pa)."""
    return np.array([theta, theta_dot, p_a_pa / PA_PER_MPA, p_b_pa / PA_PER_MPA, x_v, x_v_dot])
