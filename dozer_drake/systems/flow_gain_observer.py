"""FlowGainObserver: the valve's flow gain against the controller's model, from the measured state."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model import flow_gain
from dozer_drake.parameters import MachineParams


class FlowGainObserver(LeafSystem):
    """Estimates k, the plant's valve flow over the model's (`model.flow_gain`), for the NMPC's
    prediction model (offset-free tracking under a flow mismatch).

    Every `period_s` it takes the measured state, as the NMPC reads it before any delay
    compensation, and the one before: the pressures' rates by their difference, everything
    else at the interval's midpoint. The flows each chamber received (continuity, eqs. 9-10)
    and those the model's valve predicts at the same spool position and pressures (eqs. 5-8),
    of the chambers farther than `limit_margin_pa` from their limit valves' pressures, enter a
    least-squares ratio with forgetting time constant `time_constant_s` and a prior k = 1
    worth `prior_flow_m3_s` held for that time constant; k is clipped to `gain_range`.
    limit_smoothing_pa: the prediction model's limit-valve corner (the continuity equations
    as the model writes them).

    Input port:
      measured_state: [theta1 (rad), theta1_dot (rad/s), p_a (Pa), p_b (Pa), x_v, x_v_dot (1/s)].
    Output port:
      flow_gain: [k] (dimensionless; 1: the model's valve).
    Discrete state: [S_pp (m^6/s), S_py (m^6/s), the previous measured state (6), whether it
    is set (0 / 1)].
    """

    def __init__(self, params: MachineParams, period_s: float, time_constant_s: float,
                 prior_flow_m3_s: float, gain_range: tuple[float, float],
                 limit_margin_pa: float, limit_smoothing_pa: float):
        super().__init__()
        self._arm, self._cyl, self._valve = params.arm, params.cylinder, params.valve
        self._h = float(period_s)
        self._decay = math.exp(-self._h / time_constant_s)
        self._prior = prior_flow_m3_s**2 * time_constant_s
        self._low, self._high = map(float, gain_range)
        self._margin, self._smoothing = float(limit_margin_pa), float(limit_smoothing_pa)
        self._measured = self.DeclareVectorInputPort("measured_state", 6)
        self._state = self.DeclareDiscreteState(9)
        self.DeclareVectorOutputPort("flow_gain", 1, self._calc_gain,
                                     {self.discrete_state_ticket(self._state)})
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)

    def flows(self, previous, current) -> tuple[list[float], list[float]]:
        """(ys, phis): the received and the predicted valve flows (m^3/s) of the usable
        chambers (`model.flow_gain.usable_chamber` at the midpoint's pressure) over the
        interval from the measured state `previous` to `current`."""
        previous, current = np.asarray(previous), np.asarray(current)
        theta, theta_dot, p_a, p_b, x_v, _ = 0.5 * (previous + current)
        rates = (current[2:4] - previous[2:4]) / self._h
        received = flow_gain.received_valve_flows(self._arm, self._cyl, theta, theta_dot, p_a,
                                                  p_b, rates[0], rates[1], self._smoothing)
        predicted = flow_gain.predicted_valve_flows(self._valve, self._cyl, x_v, p_a, p_b)
        ys, phis = [], []
        for y, phi, p in zip(received, predicted, (p_a, p_b), strict=True):
            if (flow_gain.usable_chamber(self._cyl, p, self._margin) and math.isfinite(y)
                    and math.isfinite(phi)):
                ys.append(float(y))
                phis.append(float(phi))
        return ys, phis

    def gain(self, state) -> float:
        return flow_gain.gain_estimate(state[0], state[1], self._prior, self._low, self._high)

    def _calc_gain(self, context, output: BasicVector):
        output.SetAtIndex(0, self.gain(context.get_discrete_state(self._state).value()))

    def _update(self, context, discrete_state):
        state = context.get_discrete_state(self._state).CopyToVector()
        current = self._measured.Eval(context)
        sums = state[:2]
        if state[8] > 0 and np.all(np.isfinite(current)):
            ys, phis = self.flows(state[2:8], current)
            sums = flow_gain.regression_step(state[0], state[1], phis, ys, self._decay, self._h)
        if np.all(np.isfinite(current)):
            state[2:8], state[8] = current, 1.0
        state[:2] = sums
        discrete_state.get_mutable_vector(self._state).SetFromVector(state)
