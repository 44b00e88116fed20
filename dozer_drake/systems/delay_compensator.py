"""DelayCompensator: the measured state predicted forward over the known delays, for the NMPC."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model.flow_gain import with_flow_gain
from dozer_drake.model.prediction import PredictionModel, model_state, etd_rk4_sample
from dozer_drake.units import PA_PER_MPA


def valve_input_segments(time_s: float, age_s: float, dead_time_s: float,
                         sample_time_s: float) -> list[tuple[float, int]]:
    """The window [t - age, t + dead time] split where the valve's input changes: (duration,
    j) pairs in time order, j = 1 for the command held since t_{k-1} = t - Ts (the latest
    one sent before t), 2 for the one before, ... With a dead time d the valve sees at s the
    command sent at s - d, so the changes fall at t + d - j Ts."""
    start, end = time_s - age_s, time_s + dead_time_s
    segments, right, j = [], end, 1
    while right > start + 1e-12:
        left = max(start, end - j * sample_time_s)
        segments.append((right - left, j))
        right, j = left, j + 1
    return segments[::-1]


class DelayCompensator(LeafSystem):
    """Predicts the measured state forward over the delays the controller knows: from the
    time the measurement was taken (t - age) to the time its next command reaches the valve
    (t + dead time), with the prediction model (RK4, substeps no longer than the NMPC's) and
    the commands the controller sent, as the valve received them.

    The commands are kept in this system's discrete state (updated at each NMPC sample, when
    the NMPC's held command is the one it sent at t_{k-1}). The NMPC then plans from the state
    its command will act on. The reference is not shifted by the dead time (it is a fraction
    of Ts, and the previewer's samples are aligned with t_k).

    Input ports:
      measured_state: [theta1, theta1_dot, p_a (Pa), p_b (Pa), x_v, x_v_dot] taken age_s ago.
      command: the NMPC's held command (its `command` output).
      tau_ext, body_pitch: as the NMPC's (optional, 0 when unconnected).
      flow_gain: as the NMPC's (optional, 1 when unconnected: the model's valve as given).
    Output ports:
      state: the predicted state at t + dead_time_s, in the units of measured_state.
    Discrete state: the commands sent at t_{k-2}, t_{k-3}, ... (as many as the window needs).
    """

    def __init__(self, model: PredictionModel, sample_time_s: float, age_s: float,
                 dead_time_s: float):
        super().__init__()
        self._model, self._ts = model, float(sample_time_s)
        self._age, self._dead_time = float(age_s), float(dead_time_s)
        self._max_step = model.sample_time_s / model.substeps
        self._history_length = max(1, math.ceil((self._age + self._dead_time) / self._ts) + 1)
        self._measured = self.DeclareVectorInputPort("measured_state", 6)
        self._command = self.DeclareVectorInputPort("command", 1)
        self._tau_ext = self.DeclareVectorInputPort("tau_ext", 1)
        self._pitch = self.DeclareVectorInputPort("body_pitch", 1)
        self._flow_gain = self.DeclareVectorInputPort("flow_gain", 1)
        self._history = self.DeclareDiscreteState(self._history_length)
        self.DeclareVectorOutputPort("state", 6, self._calc_state)
        self.DeclarePeriodicDiscreteUpdateEvent(self._ts, 0.0, self._update)

    @staticmethod
    def _optional(port, context, default: float = 0.0) -> float:
        return float(port.Eval(context)[0]) if port.HasValue(context) else default

    def _update(self, context, discrete_state):
        history = context.get_discrete_state(self._history).CopyToVector()
        discrete_state.get_mutable_vector(self._history).SetFromVector(
            np.concatenate([self._command.Eval(context), history[:-1]]))

    def predict(self, context) -> np.ndarray:
        """The predicted state (pressures in Pa)."""
        commands = np.concatenate([self._command.Eval(context),
                                   context.get_discrete_state(self._history).value()])
        x = tuple(model_state(*self._measured.Eval(context)))
        tau_ext, pitch = self._optional(self._tau_ext, context), \
            self._optional(self._pitch, context)
        constants = with_flow_gain(self._model.constants,
                                   self._optional(self._flow_gain, context, 1.0))
        for duration, j in valve_input_segments(context.get_time(), self._age, self._dead_time,
                                                self._ts):
            steps = math.ceil(duration / self._max_step - 1e-9)
            u = float(np.clip(commands[min(j - 1, commands.size - 1)], -1.0, 1.0))
            x = etd_rk4_sample(constants, x, u, tau_ext, pitch, duration / steps, steps)
        x = np.array(x, dtype=float)
        x[2:4] *= PA_PER_MPA
        return x

    def _calc_state(self, context, output: BasicVector):
        output.SetFromVector(self.predict(context))
