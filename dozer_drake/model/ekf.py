"""The blade-state extended Kalman filter's mathematics (pure numpy, no Drake types): its
state, its process model, its measurement models (from `model.measurements`, so from the same
kinematics as the plant's sensors), and a time-stamped filter memory that applies each
measurement at the time it was taken.

State (`STATE`), all in the world or the joint: the body's elevation z and pitch phi with their
rates, the chassis IMU's pitch offset b_phi, the chassis gyro's bias b_g, the joint angle theta1
with its rate, the push-arm gyro's bias b_j and the chassis accelerometer's vertical bias b_a.
Process, once per sample period h:

    [phi, phi_dot], [theta1, theta1_dot]: constant velocity driven by white acceleration
        (spectral density q^2: Q = q^2 [[h^3/3, h^2/2], [h^2/2, h]]);
    [z, z_dot]: the same, or, when the filter reads the chassis IMU's vertical acceleration
        a (`EkfModel.reads_acceleration`), driven by it: z_dot += h (a - b_a),
        z += h z_dot + h^2/2 (a - b_a), a the mean of the two samples' readings, with
        Q = s_a^2 [[h^4/4, h^3/2], [h^3/2, h^2]] for the reading's noise s_a;
    b_phi, b_g, b_j, b_a: random walks (Q = w^2 h).

Measurements (every noise from the sensors' own settings):

    the chassis IMU's inclination  phi + b_phi          its gyro        phi_dot + b_g
    the joint's angle sensor       theta1                the arm's gyro  theta1_dot + b_j
    with suite "imu_only", the body's z and z_dot as the machine reads them (today's channels)
    a laser receiver               laser_height(x_body, z, phi, theta1)
    a GNSS antenna                 antenna_position(x_body, z, phi, theta1)   (x and z)

The body's world x and forward speed are not estimated: they pass as read. The IMU offset is
observable only through a world-frame measurement that sees the pitch (laser, blade GNSS): with
"imu_only" its variance stays at its prior.

Every update is scalar and sequential (the noises are independent), with the Joseph form of the
covariance update; the world sensors' are gated by their Mahalanobis distance against the
chi-square quantile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import NamedTuple

import numpy as np

from dozer_drake.model import measurements
from dozer_drake.parameters import ArmParams

STATE = ("z", "pitch", "z_dot", "pitch_dot", "pitch_offset", "gyro_bias", "theta1",
         "theta1_dot", "joint_gyro_bias", "acceleration_bias")
"""The filter's state, in its order (m, rad, m/s, rad/s, rad, rad/s, rad, rad/s, rad/s,
m/s^2)."""
(Z, PITCH, Z_DOT, PITCH_DOT, OFFSET, GYRO_BIAS, THETA, THETA_DOT, JOINT_BIAS,
 ACCELERATION_BIAS) = range(len(STATE))
N = len(STATE)

IMU = ("x", "z", "pitch", "x_dot", "z_dot", "pitch_rate", "theta1", "theta1_rate", "z_ddot")
"""What the machine's own sensors deliver each sample: body_pose, body_velocity, joint and
(when read) the chassis IMU's vertical acceleration."""
Z_DDOT = IMU.index("z_ddot")

VARIANCE_FLOOR = 1e-16
"""Least measurement variance (a sensor set noise-free still leaves S invertible)."""


def chi_square_cdf(x: float, dof: int) -> float:
    """P(X <= x) for X chi-square with `dof` degrees of freedom: the regularised lower gamma
    function P(dof/2, x/2) by its power series (converges for every x > 0)."""
    if x <= 0:
        return 0.0
    a, half = dof / 2.0, x / 2.0
    term = total = 1.0 / a
    k = 1
    while term > 1e-17 * total:
        term *= half / (a + k)
        total += term
        k += 1
    return math.exp(a * math.log(half) - half - math.lgamma(a)) * total


def chi_square_quantile(p: float, dof: int) -> float:
    """The p-quantile of the chi-square distribution (bisection on `chi_square_cdf`)."""
    low, high = 0.0, dof + 20.0 * math.sqrt(2.0 * dof) + 50.0
    for _ in range(200):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if chi_square_cdf(middle, dof) < p else (low, middle)
    return 0.5 * (low + high)


def constant_velocity_noise(q: float, h: float) -> np.ndarray:
    """Q of a position and its rate driven by white acceleration of spectral density q^2."""
    return q**2 * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])


@dataclass(frozen=True)
class WorldSensorModel:
    """One world-frame sensor as the filter models it: "laser" (point in the arm frame, plane)
    or an antenna set ("gnss": mount "arm" or "body", point, antennas), its variances."""

    name: str
    kind: str
    point: tuple[float, float]
    variance: tuple[float, ...]
    """laser: (height,); gnss: (x, z) with a fix, then (x, z) of a float solution."""
    plane: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount: str = "arm"
    antennas: int = 1
    horizontal: bool = True
    """gnss: apply the antennas' x as well as their z (their x tells the pitch through the
    antenna's height only if the body's x is known: see EkfSettings.gnss_horizontal)."""
    uses_float: bool = True
    """gnss: apply a float solution (weighted by its variance); False: skip it (see
    EkfSettings.float_solutions)."""


@dataclass(frozen=True)
class EkfModel:
    """Everything the filter needs, fixed for a run (`make_ekf_model`)."""

    arm: ArmParams
    h: float
    F: np.ndarray
    Q: np.ndarray
    imu_variance: dict
    """Variance per IMU channel the filter reads (an absent channel is not read)."""
    world: tuple[WorldSensorModel, ...]
    gate: float
    """Chi-square quantile of one degree of freedom beyond which a scalar update is refused."""
    history_steps: int
    reads_acceleration: bool = False
    """The body's elevation driven by the IMU's z_ddot (F couples the bias b_a in); False:
    constant velocity, b_a left at its prior."""


def make_ekf_model(arm: ArmParams, h: float, imu_std: dict, world, acceleration: dict,
                   walks: dict, gate_probability: float, history_s: float,
                   acceleration_std: float | None = None) -> EkfModel:
    """The filter's model: imu_std per IMU channel (rad, m, ...: None = not read), world
    sensors (each a `WorldSensorModel`), white accelerations {"z", "pitch", "theta1"} and random
    walks {"pitch_offset", "gyro_bias", "joint_gyro_bias", "acceleration_bias" (optional)}
    (per sqrt(s)). acceleration_std: the vertical accelerometer's noise per sample (m/s^2),
    which then drives [z, z_dot] in place of acceleration["z"]; None: not read."""
    F = np.eye(N)
    Q = np.zeros((N, N))
    for position, rate, name in ((Z, Z_DOT, "z"), (PITCH, PITCH_DOT, "pitch"),
                                 (THETA, THETA_DOT, "theta1")):
        F[position, rate] = h
        Q[np.ix_([position, rate], [position, rate])] = constant_velocity_noise(
            acceleration[name], h)
    reads_acceleration = acceleration_std is not None
    if reads_acceleration:
        gain = np.array([h**2 / 2, h])  # [z, z_dot] per unit of acceleration over one sample
        F[[Z, Z_DOT], ACCELERATION_BIAS] = -gain
        Q[np.ix_([Z, Z_DOT], [Z, Z_DOT])] = acceleration_std**2 * np.outer(gain, gain)
    for index, name in ((OFFSET, "pitch_offset"), (GYRO_BIAS, "gyro_bias"),
                        (JOINT_BIAS, "joint_gyro_bias"),
                        (ACCELERATION_BIAS, "acceleration_bias")):
        if index != ACCELERATION_BIAS or reads_acceleration:
            Q[index, index] = walks.get(name, 0.0) ** 2 * h
    variance = {name: max(std**2, VARIANCE_FLOOR) for name, std in imu_std.items()
                if std is not None}
    gate = NormalDist().inv_cdf(0.5 + gate_probability / 2) ** 2  # chi-square, 1 dof
    return EkfModel(arm, float(h), F, Q, variance, tuple(world), gate,
                    max(1, math.ceil(history_s / h - 1e-9)), reads_acceleration)


def predict(model: EkfModel, x: np.ndarray, imu_before: np.ndarray,
            imu: np.ndarray) -> np.ndarray:
    """The state one sample later: F x, plus, when the model reads it, the IMU's vertical
    acceleration over the sample (the mean of its two readings: a trapezoid)."""
    x = model.F @ x
    if model.reads_acceleration:
        a = 0.5 * (imu_before[Z_DDOT] + imu[Z_DDOT])
        x[Z] += 0.5 * model.h**2 * a
        x[Z_DOT] += model.h * a
    return x


# IMU channels: measured value's index in the IMU vector -> (state rows of H with their
# coefficients). Each is linear.
_IMU_ROWS = {"z": ((Z, 1.0),), "z_dot": ((Z_DOT, 1.0),),
             "pitch": ((PITCH, 1.0), (OFFSET, 1.0)),
             "pitch_rate": ((PITCH_DOT, 1.0), (GYRO_BIAS, 1.0)),
             "theta1": ((THETA, 1.0),), "theta1_rate": ((THETA_DOT, 1.0), (JOINT_BIAS, 1.0))}


def imu_prediction(channel: str, x: np.ndarray) -> tuple[float, np.ndarray]:
    """An IMU channel's predicted reading and its row of H."""
    row = np.zeros(N)
    for index, coefficient in _IMU_ROWS[channel]:
        row[index] = coefficient
    return float(row @ x), row


def laser_prediction(model: EkfModel, sensor: WorldSensorModel, x_body: float,
                     x: np.ndarray) -> tuple[float, np.ndarray]:
    """The laser height predicted from the state and its row of H (from
    `measurements.laser_height_partials`)."""
    pose = np.array([x_body, x[Z], x[PITCH]])
    value = float(measurements.laser_height(model.arm, sensor.point, sensor.plane, pose,
                                            x[THETA]))
    partials = measurements.laser_height_partials(model.arm, sensor.point, sensor.plane, pose,
                                                  x[THETA])
    row = np.zeros(N)
    row[[Z, PITCH, THETA]] = partials[1:]
    return value, row


def antenna_prediction(model: EkfModel, sensor: WorldSensorModel, x_body: float,
                       x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An antenna's predicted world [x, z] and its two rows of H."""
    pose = np.array([x_body, x[Z], x[PITCH]])
    value = measurements.antenna_position(model.arm, sensor.mount, sensor.point, pose,
                                          x[THETA])
    partials = measurements.antenna_position_partials(model.arm, sensor.mount, sensor.point,
                                                      pose, x[THETA])
    rows = np.zeros((2, N))
    rows[:, [Z, PITCH, THETA]] = partials[:, 1:]
    return np.asarray(value, dtype=float), rows


def scalar_update(x, P, residual: float, row, variance: float, gate: float = math.inf):
    """One scalar measurement update (Joseph form), refused if its squared Mahalanobis
    distance exceeds `gate`. Returns (x, P, accepted)."""
    ph = P @ row
    s = float(row @ ph) + variance
    if residual * residual > gate * s:
        return x, P, False
    gain = ph / s
    joseph = np.eye(N) - np.outer(gain, row)
    return x + gain * residual, joseph @ P @ joseph.T + variance * np.outer(gain, gain), True


class Step(NamedTuple):
    """The filter at one sample: its index (stamp / h), the posterior, what was applied."""

    index: int
    x: np.ndarray
    P: np.ndarray
    imu: np.ndarray
    world: tuple
    """((sensor number, message values), ...) applied at this step."""


class Memory(NamedTuple):
    """The filter's whole memory (immutable: every update makes a new one)."""

    steps: tuple
    """The last history_steps + 1 steps (`Step`), oldest first."""
    pending: tuple
    """World messages newer than the newest step: ((index, sensor number, values), ...)."""
    seen: tuple
    """Per world sensor, the index of its newest message taken in (-1: none)."""
    rejected: int
    """Scalar updates refused by the gate (a re-propagation counts its refusals again)."""
    dropped: int
    """World messages older than the history kept: never applied."""

    # Nothing in a Memory is ever changed (each update builds a new one), so a copy may be the
    # object itself: Drake copies abstract state by deepcopy at every update and Context clone.
    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


def _apply(model: EkfModel, x, P, imu: np.ndarray, world) -> tuple:
    """Every measurement of one sample: the IMU channels, then the world messages. Only the
    world messages are gated: the machine's own sensors have no outliers to fear, and a gate
    on them lets a hard acceleration of the joint (a prediction error of many sigma) lock the
    filter out of its own angle sensor."""
    rejected = 0
    for channel, variance in model.imu_variance.items():
        predicted, row = imu_prediction(channel, x)
        x, P, _ = scalar_update(x, P, imu[IMU.index(channel)] - predicted, row, variance)
    for number, values in world:
        sensor = model.world[number]
        if sensor.kind == "laser":
            if values[1] < 0.5:  # outside the window or blocked: nothing measured
                continue
            predicted, row = laser_prediction(model, sensor, imu[0], x)
            x, P, ok = scalar_update(x, P, values[0] - predicted, row, sensor.variance[0],
                                     model.gate)
            rejected += not ok
            continue
        for antenna in range(sensor.antennas):
            measured = values[3 * antenna:3 * antenna + 2]
            fixed = values[3 * antenna + 2] > 0.5
            if not fixed and not sensor.uses_float:
                continue
            variance = sensor.variance[:2] if fixed else sensor.variance[2:]
            for axis in (0, 1) if sensor.horizontal else (1,):
                predicted, rows = antenna_prediction(model, sensor, imu[0], x)
                x, P, ok = scalar_update(x, P, measured[axis] - predicted[axis], rows[axis],
                                         variance[axis], model.gate)
                rejected += not ok
    return x, P, rejected


def _step(model: EkfModel, previous: Step, index: int, imu: np.ndarray, world) -> tuple:
    x = predict(model, previous.x, previous.imu, imu)
    P = model.F @ previous.P @ model.F.T + model.Q
    x, P, rejected = _apply(model, x, P, imu, world)
    return Step(index, x, 0.5 * (P + P.T), imu, tuple(world)), rejected


def measured_prior(std: np.ndarray) -> np.ndarray:
    """The prior covariance of a state started at the sensors' first reading, from per-state
    standard deviations `std` (each a reading's noise, or a bias's prior): a reading y = s + b
    of a state s with a bias b of prior mean zero starts s at y, so s's error is b plus the
    noise, with covariance var(noise) + var(b) and -var(b) against b's (pitch and its offset,
    each rate and its gyro's bias)."""
    P = np.diag(np.asarray(std, dtype=float) ** 2)
    for state, bias in ((PITCH, OFFSET), (PITCH_DOT, GYRO_BIAS), (THETA_DOT, JOINT_BIAS)):
        P[state, state] += P[bias, bias]
        P[state, bias] = P[bias, state] = -P[bias, bias]
    return P


def initial_memory(model: EkfModel, index: int, x0: np.ndarray, P0: np.ndarray,
                   imu: np.ndarray) -> Memory:
    """The filter at sample `index` with prior (x0, P0) and nothing applied yet."""
    return Memory((Step(index, np.array(x0, dtype=float), np.array(P0, dtype=float), imu,
                        ()),), (), (-1,) * len(model.world), 0, 0)


def advance(model: EkfModel, memory: Memory, imu: np.ndarray, messages) -> Memory:
    """One sample later: `imu` is the newest IMU reading (its stamp one period after the
    newest step's), `messages` the world sensors' held messages ([stamp, values...] per
    sensor, in model.world's order; stamp < 0: none yet). A new message is applied at its
    stamp: at the new step if it is that step's, held if newer, or, if older, inserted into
    its step and the filter re-propagated from there over the IMU readings it kept."""
    steps, pending, seen = list(memory.steps), list(memory.pending), list(memory.seen)
    rejected, dropped = memory.rejected, memory.dropped
    index = steps[-1].index + 1
    for number, message in enumerate(messages):
        stamp_index = round(message[0] / model.h) if message[0] >= 0 else -1
        if stamp_index > seen[number]:
            seen[number] = stamp_index
            pending.append((stamp_index, number, np.array(message[1:], dtype=float)))
    due = [m for m in pending if m[0] <= index]
    pending = [m for m in pending if m[0] > index]
    now = [(number, values) for stamp_index, number, values in due if stamp_index == index]
    late = {}
    for stamp_index, number, values in due:
        if stamp_index == index:
            continue
        if stamp_index <= steps[0].index:  # before the oldest posterior kept: too late
            dropped += 1
            continue
        late.setdefault(stamp_index, []).append((number, values))
    first = min(late) if late else index
    oldest = steps[0].index
    replayed = steps[:first - oldest]  # up to the step before the first late stamp
    for k in range(first, index):
        old = steps[k - oldest]
        step, count = _step(model, replayed[-1], k, old.imu,
                            list(old.world) + late.get(k, []))
        replayed.append(step)
        rejected += count
    step, count = _step(model, replayed[-1], index, imu, now)
    replayed.append(step)
    rejected += count
    return Memory(tuple(replayed[-(model.history_steps + 1):]), tuple(pending), tuple(seen),
                  rejected, dropped)

