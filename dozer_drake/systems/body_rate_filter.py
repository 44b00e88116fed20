"""BodyRateFilter: the body's rates as the previewer extrapolates them, smoothed without a lag on a
steadily changing rate."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


def tracking_filter_step(rate, acceleration, measured, time_constant_s: float,
                         period_s: float):
    """One sample of the critically damped second-order tracking filter of a measured rate r:
    r_hat' = a_hat + (2 / tau) (r - r_hat), a_hat' = (r - r_hat) / tau^2 (both poles at
    -1 / tau), forward Euler over h. Its error transfer, s^2 / (s + 1 / tau)^2, is zero for a
    constant and for a ramp (a rate changing at a constant acceleration): it smooths the
    white noise above about 1 / tau without the lag of a first-order filter on a pitching body.
    Returns (r_hat, a_hat) after the sample (arrays, per channel)."""
    innovation = np.asarray(measured) - rate
    return (rate + period_s * (acceleration + 2.0 / time_constant_s * innovation),
            acceleration + period_s * innovation / time_constant_s**2)


class BodyRateFilter(LeafSystem):
    """Smooths the body's measured rates [x_dot, z_dot, pitch_dot] for the reference previewer,
    which extrapolates the body pose by them over its horizon (eq. 17): the white part of a
    gyro's reading (0.86 mrad/s per sample) becomes 0.37 mrad of preview pitch at the end of a
    0.44 s horizon, which the NMPC chases (the `sensing` study's stationary run: the preview's
    last angle jitters 0.35 mrad, against 0.04 mrad with the body's sensors noise-free).

    `tracking_filter_step` every period_s (the sensors' sample period), from the input held
    before that instant. The output is the filter's rate after the latest update (discrete
    state: no feedthrough).

    Input port:
      body_velocity: [x_dot (m/s), z_dot (m/s), pitch_dot (rad/s)] as read (or estimated).
    Output ports:
      body_velocity: the smoothed rates, same units.
      body_acceleration: their rates of change [x_ddot (m/s^2), z_ddot (m/s^2), pitch_ddot
        (rad/s^2)] (the filter's second state), for a previewer that extrapolates at constant
        acceleration.
    Discrete state: [rates (3), their rates of change (3)]; `initialize` starts the rates at
    the reading and the accelerations at zero.
    """

    def __init__(self, period_s: float, time_constant_s: float):
        super().__init__()
        self._h, self._tau = float(period_s), float(time_constant_s)
        if not (self._h > 0 and self._tau >= self._h):
            raise ValueError(f"BodyRateFilter: time_constant_s = {time_constant_s} is invalid: "
                             f"accepted a time constant >= the sample period {period_s} s "
                             "(forward Euler's stability)")
        self._velocity_in = self.DeclareVectorInputPort("body_velocity", 3)
        self._state = self.DeclareDiscreteState(6)
        self.DeclareVectorOutputPort("body_velocity", 3, self._calc_velocity,
                                     {self.discrete_state_ticket(self._state)})
        self.DeclareVectorOutputPort("body_acceleration", 3, self._calc_acceleration,
                                     {self.discrete_state_ticket(self._state)})
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)

    def initialize(self, context) -> None:
        """Starts the filter at the reading, with no acceleration."""
        context.SetDiscreteState(np.concatenate([self._velocity_in.Eval(context),
                                                 np.zeros(3)]))

    def _calc_velocity(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).value()[:3])

    def _calc_acceleration(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).value()[3:])

    def _update(self, context, discrete_state):
        state = context.get_discrete_state(self._state).value()
        measured = self._velocity_in.Eval(context)
        if not np.all(np.isfinite(measured)):  # a lost reading: coast on the estimate
            measured = state[:3] + 0.0
        rate, acceleration = tracking_filter_step(state[:3], state[3:], measured, self._tau,
                                                  self._h)
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([rate, acceleration]))
