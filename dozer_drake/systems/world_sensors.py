"""World-frame sensors of a machine-control kit: a laser receiver on a blade mast
(`LaserReceiver`) and RTK GNSS antennas (`GnssReceiver`), each sampling the plant's true body
pose and joint angle through `model.measurements` and delivering time-stamped messages late.

Both take a measurement at t_k = k / rate_hz (events at 0, T, 2T, ...) and deliver it at
t_k + latency_s (latency < T, so one message is in flight at a time). Their output holds the
newest delivered message with its time stamp t_k (-1 before the first), so that a reader can
apply it at the time it was taken. The noise is
the counter-based generator of `systems.sensors.sensor_noise`, keyed by the seed and the
sensor's stream and counted by the sample number: it depends on nothing outside the Context.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model import measurements
from dozer_drake.parameters import ArmParams
from dozer_drake.sensing_settings import GnssParams, LaserReceiverParams
from dozer_drake.systems.sensors import STREAMS, sensor_noise

WORLD_STREAMS = {"laser": 11, "gnss_blade": 12, "gnss_cab": 13, "gnss_blade_float": 14,
                 "gnss_cab_float": 15, "vertical_acceleration": 16}
"""Noise streams of the world sensors, apart from the machine's own (`sensors.STREAMS`)."""
assert not set(WORLD_STREAMS.values()) & set(STREAMS.values())


def in_intervals(t: float, intervals) -> int:
    """The index of the [start, end) interval holding t, or -1."""
    for i, (start, end) in enumerate(intervals):
        if start <= t < end:
            return i
    return -1


class _LatentSensor(LeafSystem):
    """A sensor that takes a message of `size` values at k T and delivers it at k T + latency.

    Discrete state: [sample counter, the sensor's own memory (memory_size), the message taken
    before (1 + size: stamp, values), the newest message taken (1 + size)]. The output is the
    newest message from latency_s after its stamp on, the one before until then (a
    comparison of the Context's time, so that no second event is needed). Subclasses give
    `_measure(context, count, memory) -> (values, memory)`."""

    def __init__(self, size: int, memory_size: int, period_s: float, latency_s: float):
        super().__init__()
        self._size, self._memory_size = int(size), int(memory_size)
        self._period, self._latency = float(period_s), float(latency_s)
        self._body_pose = self.DeclareVectorInputPort("body_pose", 3)
        self._joint_state = self.DeclareVectorInputPort("joint_state", 2)
        initial = np.concatenate([np.zeros(1 + self._memory_size),
                                  np.tile(np.concatenate([[-1.0], np.zeros(self._size)]), 2)])
        self._state_index = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._take)

    @property
    def period_s(self) -> float:
        return self._period

    @property
    def latency_s(self) -> float:
        return self._latency

    def _split(self, state):
        m, n = self._memory_size, 1 + self._size
        return state[0], state[1:1 + m], state[1 + m:1 + m + n], state[1 + m + n:]

    def _calc_message(self, context, output: BasicVector) -> None:
        _, _, before, newest = self._split(context.get_discrete_state(self._state_index)
                                           .value())
        # 1 ns of slack: the stamp and the delivery instant are sums of floating-point periods.
        delivered = context.get_time() >= newest[0] + self._latency - 1e-9
        output.SetFromVector(newest if delivered else before)

    def _take(self, context, discrete_state) -> None:
        count, memory, _, newest = self._split(
            context.get_discrete_state(self._state_index).CopyToVector())
        values, memory = self._measure(context, int(count), memory)
        taken = np.concatenate([[context.get_time()], values])
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(
            np.concatenate([[count + 1.0], memory, newest, taken]))


class LaserReceiver(_LatentSensor):
    """A proportional laser receiver on a blade mast (LaserReceiverParams): the height of its
    reference point above the rotating laser's plane (`measurements.laser_height`), plus white
    noise, rounded to its resolution; outside its window or while the beam is blocked, no
    measurement (flag 0, height 0).

    Input ports:
      body_pose: the plant's true body [x (m), z (m), pitch (rad)].
      joint_state: the plant's true [theta1 (rad), theta1_dot (rad/s)].
    Output ports:
      laser: [stamp (s, -1 before the first message), height (m), valid (1: on the strip and
        not blocked, 0: no measurement)], delivered latency_s after its stamp.
    """

    def __init__(self, params: LaserReceiverParams, arm: ArmParams, plane_elevation_m: float,
                 seed: int = 0):
        super().__init__(2, 0, 1.0 / params.rate_hz, params.latency_s)
        self._params, self._arm, self._seed = params, arm, int(seed)
        self._plane = (float(plane_elevation_m), params.plane_slope, params.transmitter_x_m)
        self.DeclareVectorOutputPort("laser", 3, self._calc_message,
                                     prerequisites_of_calc={self.xd_ticket(),
                                                            self.time_ticket()})

    @property
    def plane(self) -> tuple[float, float, float]:
        """(elevation at the transmitter (m), slope, transmitter x (m))."""
        return self._plane

    def _measure(self, context, count, memory):
        p = self._params
        height = float(measurements.laser_height(self._arm, p.receiver_point_in_arm_m,
                                                 self._plane, self._body_pose.Eval(context),
                                                 self._joint_state.Eval(context)[0]))
        if p.noise_m > 0:
            height += p.noise_m * sensor_noise(self._seed, WORLD_STREAMS["laser"], count, 1)[0]
        if p.resolution_m > 0:
            height = round(height / p.resolution_m) * p.resolution_m
        valid = abs(height) <= p.window_m / 2 and in_intervals(context.get_time(),
                                                                p.blocked_s) < 0
        return (np.array([height, 1.0]) if valid else np.zeros(2)), memory


class GnssReceiver(_LatentSensor):
    """RTK GNSS antennas (GnssParams) on the blade's masts (mount "arm") or on the cab ("body"):
    each antenna's world [x, z] (`measurements.antenna_position`) plus white noise and a
    first-order Gauss-Markov multipath,

        m_k = a m_{k-1} + sqrt(1 - a^2) s_m n_k,   a = exp(-T / tau),   m_0 = s_m n_0,

    stationary with standard deviation s_m and autocorrelation exp(-|dt| / tau); during a fix
    loss the receiver flags a float solution and adds its error (drawn once per interval and
    antenna, standard deviation float_error_m per axis).

    Input ports: body_pose, joint_state (as LaserReceiver).
    Output ports:
      gnss: [stamp (s, -1 before the first message), then per antenna x (m), z (m), fixed
        (1: RTK fixed, 0: float)], delivered latency_s after its stamp.
    Discrete state memory: the multipath [x, z] per antenna.
    """

    def __init__(self, params: GnssParams, arm: ArmParams, mount: str, antennas: int,
                 seed: int = 0):
        if mount not in ("arm", "body"):
            raise ValueError(f"GnssReceiver.mount = {mount!r} is invalid: accepted 'arm' or "
                             "'body'")
        self._n = int(antennas)
        super().__init__(3 * self._n, 2 * self._n, 1.0 / params.rate_hz, params.latency_s)
        self._params, self._arm, self._mount, self._seed = params, arm, mount, int(seed)
        self._point = (params.blade_antenna_in_arm_m if mount == "arm"
                       else params.cab_antenna_in_body_m)
        name = "gnss_blade" if mount == "arm" else "gnss_cab"
        self._stream, self._float_stream = WORLD_STREAMS[name], WORLD_STREAMS[f"{name}_float"]
        self._a = math.exp(-self.period_s / params.multipath_time_constant_s)
        self.DeclareVectorOutputPort("gnss", 1 + 3 * self._n, self._calc_message,
                                     prerequisites_of_calc={self.xd_ticket(),
                                                            self.time_ticket()})

    @property
    def antennas(self) -> int:
        return self._n

    @property
    def mount(self) -> str:
        return self._mount

    @property
    def point(self) -> list[float]:
        return list(self._point)

    def _measure(self, context, count, memory):
        p, n = self._params, self._n
        white_std = np.tile(p.white_noise_m, n)
        multipath_std = np.tile(p.multipath_m, n)
        draws = sensor_noise(self._seed, self._stream, count, 4 * n)
        if count == 0:
            multipath = multipath_std * draws[2 * n:]
        else:
            multipath = self._a * memory + math.sqrt(1.0 - self._a**2) * multipath_std * \
                draws[2 * n:]
        position = measurements.antenna_position(self._arm, self._mount, self._point,
                                                 self._body_pose.Eval(context),
                                                 self._joint_state.Eval(context)[0])
        measured = np.tile(position, n) + white_std * draws[:2 * n] + multipath
        fixed = np.ones(n)
        loss = in_intervals(context.get_time(), p.fix_loss_s)
        if loss >= 0:
            measured = measured + p.float_error_m * sensor_noise(self._seed, self._float_stream,
                                                                 loss, 2 * n)
            fixed[:] = 0.0
        values = np.column_stack([measured.reshape(n, 2), fixed]).ravel()
        return values, multipath
