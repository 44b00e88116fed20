"""The values a faulted controller input coasts on: the NMPC's state on its own prediction model
(`ModelCoaster`), a body pose on its rates (`RateCoaster`). An `InputMonitor` passes them on in
place of an invalid message (its "coasted" input)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model.prediction import PredictionModel, model_state
from dozer_drake.units import PA_PER_MPA


def coasted_state(model: PredictionModel, state: np.ndarray, u: float, elapsed_s: float,
                  tau_ext: float = 0.0, pitch: float = 0.0, flow_gain: float = 1.0
                  ) -> np.ndarray:
    """The measured-state vector [theta1, theta1_dot, p_a (Pa), p_b (Pa), x_v, x_v_dot]
    elapsed_s after `state`, predicted by the NMPC's model (`PredictionModel.advance`: its
    own discretisation, substeps no longer than the NMPC's; its valve's flow times
    flow_gain, as the NMPC's) with the valve command u held."""
    x = model.with_flow_gain(flow_gain).advance(model_state(*state),
                                                float(np.clip(u, -1.0, 1.0)), elapsed_s,
                                                tau_ext, pitch)
    x[2:4] *= PA_PER_MPA
    return x


class ModelCoaster(LeafSystem):
    """The NMPC's state coasted on the NMPC's own model: what a faulted joint, pressure or
    spool input reads in place of its sensor.

    At each controller sample t_k it keeps the state the NMPC read then (`state`: measured
    where the inputs are valid, coasted where not) with the external torque, the body pitch
    and the flow gain the NMPC's model had; its output at t in (t_k, t_{k+1}] is that state predicted over
    t - t_k (`coasted_state`) under the command sent since t_k (`command`, the supervisor's:
    centre in the safe state). At t_{k+1} that is the model's one-step prediction, the value
    the NMPC then reads for a faulted input, so that input follows the model step by step while
    the valid ones keep resetting it to the measurements.

    The output reads `command` (held over the sample) but not `state`: the command is the
    NMPC's discrete state, so the loop state -> monitors -> this output -> monitors is not
    algebraic. With delays.compensate the state is the measurement's (age_s old) and the
    command the one sent (the delay compensator places it in time; here the valve's dead
    time and the age are neglected over one sample).

    Input ports:
      state: the NMPC's measured state [theta1, theta1_dot, p_a (Pa), p_b (Pa), x_v, x_v_dot]
        before any delay compensation.
      command: the valve command sent (normalised).
      tau_ext, body_pitch: as the NMPC's (optional, 0 when unconnected), read at the samples.
      flow_gain: as the NMPC's (optional, 1 when unconnected), read at the samples.
    Output ports:
      state: the coasted state, in the units of `state`; NaN before the first sample.
    Discrete state: [state at the last sample (6), tau_ext, body_pitch, its time (NaN: none),
      flow_gain]. (The inputs read at the samples only: each is computed from the state.)
    """

    def __init__(self, model: PredictionModel, sample_time_s: float):
        super().__init__()
        self._model = model
        self._state = self.DeclareVectorInputPort("state", 6)
        self._command = self.DeclareVectorInputPort("command", 1)
        self._tau_ext = self.DeclareVectorInputPort("tau_ext", 1)
        self._pitch = self.DeclareVectorInputPort("body_pitch", 1)
        self._flow_gain = self.DeclareVectorInputPort("flow_gain", 1)
        self._kept = self.DeclareDiscreteState(np.full(10, math.nan))
        self.DeclarePeriodicDiscreteUpdateEvent(sample_time_s, 0.0, self._keep)
        # Not on `state`: that input reads this output wherever a monitor coasts.
        self.DeclareVectorOutputPort("state", 6, self._calc_state, prerequisites_of_calc={
            self.xd_ticket(), self.time_ticket(), self._command.ticket()})

    @staticmethod
    def _optional(port, context, default: float = 0.0) -> float:
        return float(port.Eval(context)[0]) if port.HasValue(context) else default

    def _keep(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._kept).SetFromVector(np.concatenate([
            self._state.Eval(context), [self._optional(self._tau_ext, context),
                                        self._optional(self._pitch, context),
                                        context.get_time(),
                                        self._optional(self._flow_gain, context, 1.0)]]))

    def _calc_state(self, context, output: BasicVector):
        kept = context.get_discrete_state(self._kept).get_value()
        if math.isnan(kept[8]) or not np.all(np.isfinite(kept[:6])):
            output.SetFromVector(np.full(6, math.nan))
            return
        output.SetFromVector(coasted_state(self._model, kept[:6], self._command.Eval(context)[0],
                                           context.get_time() - kept[8], kept[6], kept[7],
                                           kept[9]))


class RateCoaster(LeafSystem):
    """A value coasted on its rates: the body pose [x, z, pitch] on the body's velocity (the
    body drives on while its pose message is faulted; a held pose would put the blade's
    reference where the body was).

    At each controller sample t_k it keeps the value read then (`value`: measured or coasted)
    and the rate; its output at t in (t_k, t_{k+1}] is that value plus the trapezoid of the
    rate over t - t_k.

    Input ports:
      value: the value the controller read (size).
      rate: its rate (size; unit per s).
    Output ports:
      value: the coasted value; NaN before the first sample.
    Discrete state: [value at the last sample, the rate then, its time (NaN: none)].
    """

    def __init__(self, size: int, sample_time_s: float):
        super().__init__()
        self._n = size
        self._value = self.DeclareVectorInputPort("value", size)
        self._rate = self.DeclareVectorInputPort("rate", size)
        self._kept = self.DeclareDiscreteState(np.full(2 * size + 1, math.nan))
        self.DeclarePeriodicDiscreteUpdateEvent(sample_time_s, 0.0, self._keep)
        self.DeclareVectorOutputPort("value", size, self._calc_value, prerequisites_of_calc={
            self.xd_ticket(), self.time_ticket(), self._rate.ticket()})

    def _keep(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._kept).SetFromVector(np.concatenate([
            self._value.Eval(context), self._rate.Eval(context), [context.get_time()]]))

    def _calc_value(self, context, output: BasicVector):
        kept = context.get_discrete_state(self._kept).get_value()
        n = self._n
        value, rate, time_s = kept[:n], kept[n:2 * n], kept[2 * n]
        elapsed = context.get_time() - time_s
        output.SetFromVector(value + 0.5 * (rate + self._rate.Eval(context)) * elapsed)
