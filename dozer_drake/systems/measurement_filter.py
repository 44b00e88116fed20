"""ComplementaryFilter: an angle fused with its rate gyro, as machine-control kits fuse their
inclination and angle sensors (the angle for the absolute value, the gyro for what changes).

Per channel, once per sample period h (synchronous with the sensors it reads):

    q_hat_k = a (q_hat_{k-1} + h v_{k-1}) + (1 - a) q_k,      a = tau / (tau + h)

with q_k, v_k the measured angle and rate. The angle's white noise (std s_q) is averaged over
about tau, and the gyro's (std s_v per sample) integrates over the same window: the fused
angle's error variance is about s_v^2 h tau / 2 + s_q^2 h / (2 tau), least at tau = s_q / s_v.
A constant gyro bias b leaves a steady offset b tau; an angle bias passes unchanged (nothing
here can see it). tau = 0 passes the measured angle through.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class ComplementaryFilter(LeafSystem):
    """Fuses n measured angles with their measured rates.

    Input ports:
      measured_state: [q (n), v (n)], Drake's position-then-velocity order (a sensor's held
        output).
    Output ports:
      state: [q_hat (n), v (n)]: the fused angles, the rates as measured (direct feedthrough:
        the newest sample counts at once).
    Discrete state: [q_hat_{k-1}, v_{k-1}], updated at 0, h, 2h, ... from the input held before
    that instant (the previous sample), so that between samples the output combines it with
    the newest one. `initialize` sets it so that the output starts at the measurement. The
    sensors' initial reading stands for a sample before t = 0 though it was taken at t = 0, so
    a joint moving at the start (rate v) begins a h v ahead, an error that decays as a^k.
    """

    def __init__(self, size: int, sample_period_s: float, time_constants_s):
        super().__init__()
        self._n, self._h = int(size), float(sample_period_s)
        tau = np.broadcast_to(np.asarray(time_constants_s, dtype=float), (self._n,)).copy()
        if not (self._h > 0 and np.all(np.isfinite(tau)) and np.all(tau >= 0)):
            raise ValueError(f"ComplementaryFilter: sample_period_s = {sample_period_s} and "
                             f"time_constants_s = {time_constants_s} are invalid: accepted a "
                             "period > 0 and finite time constants >= 0")
        self._a = tau / (tau + self._h)
        self._measured = self.DeclareVectorInputPort("measured_state", 2 * self._n)
        self._state_index = self.DeclareDiscreteState(2 * self._n)
        self.DeclareVectorOutputPort("state", 2 * self._n, self._calc_state,
                                     prerequisites_of_calc={self.xd_ticket(),
                                                            self.all_input_ports_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)

    @property
    def blend(self) -> np.ndarray:
        """a = tau / (tau + h) per channel: the weight of the gyro-propagated estimate."""
        return self._a.copy()

    def _fused(self, context) -> tuple[np.ndarray, np.ndarray]:
        n = self._n
        measured = self._measured.Eval(context)
        previous = context.get_discrete_state(self._state_index).value()
        predicted = previous[:n] + self._h * previous[n:]
        return self._a * predicted + (1.0 - self._a) * measured[:n], measured[n:]

    def initialize(self, context) -> None:
        """The output at the current measurement: q_hat_{k-1} + h v_{k-1} = q, v_{k-1} = v."""
        measured = self._measured.Eval(context)
        q, v = measured[:self._n], measured[self._n:]
        context.SetDiscreteState(self._state_index, np.concatenate([q - self._h * v, v]))

    def _calc_state(self, context, output: BasicVector) -> None:
        output.SetFromVector(np.concatenate(self._fused(context)))

    def _update(self, context, discrete_state) -> None:
        q_hat, v = self._fused(context)
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(
            np.concatenate([q_hat, v]))
