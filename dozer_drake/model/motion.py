"""The vehicle body's motion as functions (no Drake systems): the prescribed knot spline and
its evaluation, and the paper's constant-rate extrapolation over the horizon (eq. 17)."""

from __future__ import annotations

import numpy as np
from pydrake.trajectories import PiecewisePolynomial


def body_pose_trajectory(times_s, x_m, z_m, pitch_rad) -> PiecewisePolynomial:
    """A C2 cubic spline through the knots (3 x N, rows x, z, pitch), with zero rates at both ends
    so that the body starts and ends at rest; a single knot gives a constant pose."""
    values = np.vstack([x_m, z_m, pitch_rad]).astype(float)
    times = np.asarray(times_s, dtype=float)
    if times.size == 1:
        return PiecewisePolynomial(values[:, :1])
    if times.size == 2:
        return PiecewisePolynomial.CubicHermite(times, values, np.zeros_like(values))
    rest = np.zeros((values.shape[0], 1))
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(times, values, rest, rest)


class PrescribedBodyPath:
    """The body's world pose over time: a knot spline (`body_pose_trajectory`) plus a constant
    forward speed on x. Before the first and after the last knot the spline holds its end
    values (so its rates are zero there)."""

    def __init__(self, trajectory: PiecewisePolynomial, speed_m_s: float = 0.0):
        self.speed_m_s = float(speed_m_s)
        self._trajectories = [trajectory, trajectory.derivative(1), trajectory.derivative(2)]

    def trajectory(self, hold_until_s: float = 1.0e6) -> PiecewisePolynomial:
        """The pose over [min(0, first knot), hold_until_s] as one PiecewisePolynomial whose value
        and first two derivatives are those of `evaluate` (up to the instants of the end
        knots, where the second derivative takes the held side): the knot spline plus
        speed_m_s t on x, and before the first or after the last knot the end pose held plus
        the forward speed, as straight segments. A TrajectorySource of it (C++) then gives
        the body's motion without a Python call per evaluation."""
        spline, v = self._trajectories[0], self.speed_m_s

        def straight(t0: float, t1: float, pose: np.ndarray) -> PiecewisePolynomial:
            ends = np.column_stack([pose, pose]) + np.outer([1.0, 0.0, 0.0], [v * t0, v * t1])
            return PiecewisePolynomial.FirstOrderHold([t0, t1], ends)

        first, last = spline.start_time(), spline.end_time()
        if not (np.isfinite(first) and np.isfinite(last) and last > first):  # a single knot
            return straight(0.0, hold_until_s, spline.value(0.0).ravel())
        pieces = []
        if first > 0.0:
            pieces.append(straight(0.0, first, spline.value(first).ravel()))
        breaks = np.array(spline.get_segment_times())
        ramp = np.outer([1.0, 0.0, 0.0], v * breaks)
        pieces.append(spline + PiecewisePolynomial.FirstOrderHold(breaks, ramp))
        pieces.append(straight(last, max(hold_until_s, last + 1.0), spline.value(last).ravel()))
        trajectory = pieces[0]
        for piece in pieces[1:]:
            trajectory.ConcatenateInTime(piece)
        return trajectory

    def evaluate(self, t: float, order: int) -> np.ndarray:
        """The pose [x, z, pitch] (order 0), velocity (1) or acceleration (2) at time t."""
        traj = self._trajectories[order]
        inside = traj.start_time() <= t <= traj.end_time()
        value = traj.value(t).ravel() if (inside or order == 0) else np.zeros(3)
        if order == 0:
            value = value + np.array([self.speed_m_s * t, 0.0, 0.0])
        elif order == 1:
            value = value + np.array([self.speed_m_s, 0.0, 0.0])
        return value


def extrapolate_body_pose(pose, velocity, dt, acceleration=None):
    """Eq. (17): the body pose dt seconds ahead with constant x, z and pitch rates; with an
    `acceleration`, at constant accelerations instead (pose + v dt + a dt^2 / 2)."""
    dt = np.asarray(dt)[:, None]
    rate = np.asarray(velocity)[None, :]
    if acceleration is not None:
        rate = rate + 0.5 * dt * np.asarray(acceleration)[None, :]
    return np.asarray(pose)[None, :] + dt * rate
