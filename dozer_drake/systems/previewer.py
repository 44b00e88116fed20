"""ReferencePreviewer: the world-frame blade-edge reference mapped to joint space over the horizon
(paper Sec. IV, Table 1, eqs. 16-17)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model import kinematics
from dozer_drake.model.motion import extrapolate_body_pose
from dozer_drake.parameters import ArmParams
from dozer_drake.reference import DesiredElevation


class ReferencePreviewer(LeafSystem):
    """Table 1: predict the body pose at t0 + k Ts by eq. (17), construct the desired edge point
    in the world, and solve the inverse kinematics for theta1_ref(k). Table 1 loops over
    m = 0..Np-1 while eq. (15) needs theta1_ref at t0 + k Ts for k = 1..Np; this previewer
    computes those (k = 1..Np), so that each reference is aligned with the prediction it is
    compared with.

    With delay compensation (measurement_age_s, dead_time_s) the references are those at
    t0 + dead time + k Ts, for body poses predicted from the measurement's time, and
    reference_now is the one at t0 for the body pose predicted over the measurement's age.

    In the space domain the desired elevation is taken at the edge's predicted world x, computed
    from the predicted body pose with the blade's current pose in the body frame (the paper's
    simplification, Sec. IV); `ik_iterations` > 0 refines that x with the angle just solved.

    Input ports:
      body_pose: measured body [x (m), z (m), pitch (rad)].
      body_velocity: measured body [x_dot (m/s), z_dot (m/s), pitch_dot (rad/s)].
      joint_state: [theta1 (rad), theta1_dot (rad/s)].
      body_acceleration: [x_ddot (m/s^2), z_ddot (m/s^2), pitch_ddot (rad/s^2)]; optional:
        connected, the poses are extrapolated at constant accelerations (`nmpc.previewer.
        extrapolation` "constant_acceleration"), else at the paper's constant rates.
    Output ports:
      preview: theta1_ref at t0 + k Ts, k = 1..Np (rad).
      reference_now: [theta1_ref at t0 for the measured body pose, predicted to t0 over the
        measurement's age when compensating (rad), desired edge elevation at t0 (m)], for
        logging and plots.
      horizon_end_pose: the body pose [x, z, pitch] predicted for t0 + Np Ts, to measure the
        preview's body-motion prediction against what happened.
    """

    def __init__(self, arm: ArmParams, desired: DesiredElevation, sample_time_s: float,
                 horizon: int, ik_iterations: int = 0, measurement_age_s: float = 0.0,
                 dead_time_s: float = 0.0):
        super().__init__()
        self._arm, self._desired = arm, desired
        self._offsets = sample_time_s * np.arange(1, horizon + 1)
        # Delay compensation (systems.delay_compensator): the NMPC plans from t0 + dead time,
        # so its references are taken dead_time_s later, and the body pose, measured
        # measurement_age_s ago, is predicted over that age as well. Both 0: the paper's.
        self._reference_offsets = dead_time_s + self._offsets
        self._pose_offsets = measurement_age_s + self._reference_offsets
        self._age = float(measurement_age_s)
        self._ik_iterations = int(ik_iterations)
        self._body_pose = self.DeclareVectorInputPort("body_pose", 3)
        self._body_velocity = self.DeclareVectorInputPort("body_velocity", 3)
        self._joint_state = self.DeclareVectorInputPort("joint_state", 2)
        self._body_acceleration = self.DeclareVectorInputPort("body_acceleration", 3)
        self.DeclareVectorOutputPort("preview", horizon, self._calc_preview)
        self.DeclareVectorOutputPort("reference_now", 2, self._calc_now)
        self.DeclareVectorOutputPort("horizon_end_pose", 3, self._calc_horizon_end)

    def predicted_poses(self, context, pose, velocity, offsets) -> np.ndarray:
        """Body poses at t0 + offsets: eq. (17), constant rates (the paper's previewer), or
        constant accelerations with body_acceleration connected."""
        acceleration = (self._body_acceleration.Eval(context)
                        if self._body_acceleration.HasValue(context) else None)
        return extrapolate_body_pose(pose, velocity, offsets, acceleration)

    def joint_references(self, t0, pose, velocity, theta1, offsets, poses=None) -> np.ndarray:
        """theta1_ref at t0 + offsets for the measured body state and joint angle (the body
        poses extrapolated by eq. 17 unless predicted `poses` are given)."""
        if poses is None:
            poses = extrapolate_body_pose(pose, velocity, offsets)
        theta = np.full(len(offsets), float(theta1))
        for _ in range(1 + self._ik_iterations):
            edge_x = kinematics.edge_in_world(self._arm, poses, theta)[:, 0]
            elevation = self._desired.at_edge(t0 + offsets, edge_x)
            theta, _ = kinematics.joint_angle_for_edge_elevation(self._arm, poses, elevation)
        return theta

    def _inputs(self, context):
        return (self._body_pose.Eval(context), self._body_velocity.Eval(context),
                self._joint_state.Eval(context)[0])

    def _calc_preview(self, context, output: BasicVector):
        pose, velocity, theta1 = self._inputs(context)
        poses = self.predicted_poses(context, pose, velocity, self._pose_offsets)
        output.SetFromVector(self.joint_references(context.get_time(), pose, velocity, theta1,
                                                   self._reference_offsets, poses))

    def _calc_horizon_end(self, context, output: BasicVector):
        pose, velocity, _ = self._inputs(context)
        output.SetFromVector(self.predicted_poses(context, pose, velocity, self._offsets[-1:])[0])

    def _calc_now(self, context, output: BasicVector):
        pose, velocity, theta1 = self._inputs(context)
        t = context.get_time()
        if self._age > 0:  # the body now, as the preview predicts it (eq. 17 over the age)
            pose = self.predicted_poses(context, pose, velocity, np.array([self._age]))[0]
        theta_ref = self.joint_references(t, pose, velocity, theta1, np.zeros(1),
                                          pose[None, :])[0]
        edge_x = kinematics.edge_in_world(self._arm, pose, theta1)[0]
        output.SetFromVector([theta_ref, self._desired.at_edge(t, edge_x)[0]])
