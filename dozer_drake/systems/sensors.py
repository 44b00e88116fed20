"""SampledSensor: a signal read as a machine's sensor reads it (sampled, lagged, noisy, biased,
quantised, delayed on the bus), and the factory of the dozer's sensors from SensorParams."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.parameters import SensorParams


def sensor_noise(seed: int, stream: int, sample: int, size: int) -> np.ndarray:
    """Standard normal noise of one sample: a counter-based generator (Philox) keyed by the
    seed and the sensor's stream and counted by the sample's number, so the noise depends on
    nothing but these three integers (no generator state outside the Context). The sample's
    number is the counter's second word: the generator counts blocks in the first, so each
    sample draws from blocks of its own even when a normal's rejection takes more than one."""
    bit_generator = np.random.Philox(key=np.array([seed, stream], dtype=np.uint64),
                                     counter=np.array([0, sample, 0, 0], dtype=np.uint64))
    return np.random.Generator(bit_generator).standard_normal(size)


class SampledSensor(LeafSystem):
    """Samples its input every `sample_period_s` (events at 0, h, 2h, ...) and holds the result:

        z_k = z_{k-1} + (1 - exp(-h / tau)) (x(t_k) - z_{k-1})    first-order lag (tau = 0: none)
        y_k = quantise(z_k + bias + std * n_k)                      n_k standard normal
        output on [t_k, t_{k+1}) = y_{k - delay_steps}               bus transport delay

    per channel; quantise rounds to a multiple of the channel's quantum (0: none).

    Input ports:
      true: the plant's signal (size channels).
    Output ports:
      measured: the held, delayed measurement.
    Discrete state: [sample counter, lag states (size), the last delay_steps + 1 samples], all
    in the Context; `initialize` sets the lag and the history to the noise-free reading of the
    current input so that the sensor reads the initial state before its first samples.
    """

    def __init__(self, size: int, sample_period_s: float, noise_std, bias=None, quantum=None,
                 time_constant_s=None, delay_steps: int = 0, seed: int = 0, stream: int = 0):
        super().__init__()
        self._n, self._h = int(size), float(sample_period_s)
        zeros = np.zeros(self._n)
        self._std = np.broadcast_to(np.asarray(noise_std, dtype=float), (self._n,)).copy()
        self._bias = zeros if bias is None else np.asarray(bias, dtype=float).reshape(self._n)
        self._quantum = zeros if quantum is None else np.broadcast_to(
            np.asarray(quantum, dtype=float), (self._n,)).copy()
        tau = zeros if time_constant_s is None else np.broadcast_to(
            np.asarray(time_constant_s, dtype=float), (self._n,))
        self._lag_gain = np.array([1.0 if t == 0 else -math.expm1(-self._h / t) for t in tau])
        self._delay_steps, self._seed, self._stream = int(delay_steps), int(seed), int(stream)
        self._true = self.DeclareVectorInputPort("true", self._n)
        self._history_length = self._delay_steps + 1
        self._state_index = self.DeclareDiscreteState(self._n * (2 + self._delay_steps) + 1)
        self.DeclareVectorOutputPort("measured", self._n, self._calc_measured,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)

    @property
    def size(self) -> int:
        return self._n

    @property
    def sample_period_s(self) -> float:
        return self._h

    @property
    def noise_std(self) -> np.ndarray:
        """Per-channel standard deviation of the noise."""
        return self._std.copy()

    @property
    def bias(self) -> np.ndarray:
        return self._bias.copy()

    @property
    def quantum(self) -> np.ndarray:
        """Per-channel quantisation step (0: none)."""
        return self._quantum.copy()

    def _quantise(self, y):
        q = self._quantum
        return np.where(q > 0, np.round(y / np.where(q > 0, q, 1.0)) * q, y)

    def _split(self, state):
        n = self._n
        return state[0], state[1:1 + n], state[1 + n:].reshape(self._history_length, n)

    def initialize(self, context) -> None:
        """Lag and history at the current input's noise-free reading (counter at zero)."""
        x = self._true.Eval(context)
        reading = self._quantise(x + self._bias)
        context.SetDiscreteState(np.concatenate([[0.0], x, np.tile(reading,
                                                                   self._history_length)]))

    def _calc_measured(self, context, output: BasicVector):
        _, _, history = self._split(context.get_discrete_state(self._state_index).value())
        output.SetFromVector(history[0])  # the oldest sample kept: delay_steps samples ago

    def _update(self, context, discrete_state):
        count, lag, history = self._split(
            context.get_discrete_state(self._state_index).CopyToVector())
        lag = lag + self._lag_gain * (self._true.Eval(context) - lag)
        noise = self._std * sensor_noise(self._seed, self._stream, int(count), self._n) \
            if np.any(self._std > 0) else 0.0
        sample = self._quantise(lag + self._bias + noise)
        history = np.vstack([history[1:], sample])
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(
            np.concatenate([[count + 1.0], lag, history.ravel()]))


# Noise streams: one per sensor, so that switching one sensor on or off leaves the others'
# noise unchanged.
STREAMS = {"joint": 1, "pressures": 2, "body_pose": 3, "body_velocity": 4, "spool": 5,
           "spool_echo": 6}


def make_sensors(params: SensorParams, delay_steps: int, spool_natural_frequency_rad_s: float
                 ) -> dict[str, SampledSensor]:
    """The dozer's sensors by name: joint [theta1, theta1_dot], pressures [p_a, p_b], body_pose
    [x, z, pitch], body_velocity [x_dot, z_dot, pitch_dot] and, with measure_spool, spool
    [x_v, x_v_dot]. z_dot is not measured by these sensors and passes sampled but exact."""
    h, seed = params.sample_period_s, params.seed
    joint, pressure, body = params.joint, params.pressure, params.body

    def sensor(name, std, **kwargs):
        return SampledSensor(len(std), h, std, delay_steps=delay_steps, seed=seed,
                             stream=STREAMS[name], **kwargs)

    sensors = {
        "joint": sensor("joint", [joint.angle_noise_rad, joint.rate_noise_rad_s],
                        bias=[joint.angle_bias_rad, joint.rate_bias_rad_s],
                        quantum=[joint.angle_resolution_rad, 0.0]),
        "pressures": sensor("pressures", [pressure.noise_pa] * 2, bias=pressure.bias_pa,
                            quantum=pressure.quantum_pa,
                            time_constant_s=pressure.time_constant_s),
        "body_pose": sensor("body_pose", [body.position_noise_m, body.position_noise_m,
                                          body.pitch_noise_rad],
                            bias=[0.0, 0.0, body.pitch_bias_rad]),
        "body_velocity": sensor("body_velocity", [body.speed_noise_m_s, 0.0,
                                                  body.pitch_rate_noise_rad_s],
                                bias=[0.0, 0.0, body.pitch_rate_bias_rad_s]),
    }
    if params.measure_spool:
        sensors["spool"] = sensor("spool", [params.spool_noise,
                                            params.spool_noise * spool_natural_frequency_rad_s])
    return sensors
