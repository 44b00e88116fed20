"""BladeStateEkf: one extended Kalman filter over every sensor the machine carries (the IMUs,
the joint sensor and, with a machine-control kit, a laser receiver and GNSS antennas), in place
of the complementary filters (`systems.measurement_filter`) when the scenario selects it
(`Scenario.sensing.estimator: ekf`). Its mathematics is `model.ekf`."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model import ekf


class BladeStateEkf(LeafSystem):
    """Runs `model.ekf.advance` once per sample period h, at h/2, 3h/2, ...: half a period after
    the sensors' samples, on what they hold then (the sample taken at k h - d h for a bus delay
    of d samples). The estimate it outputs is therefore as old as the sensors' readings that
    the complementary filters pass on (one period plus the bus delay), and the delay
    compensator predicts it forward as before. No direct feedthrough.

    Input ports:
      joint: measured [theta1 (rad), theta1_dot (rad/s)].
      body_pose: measured body [x (m), z (m), pitch (rad)].
      body_velocity: measured body [x_dot (m/s), z_dot (m/s), pitch_dot (rad/s)].
      one port per world sensor of the model, by its name (laser: [stamp, height, valid];
        gnss_blade, gnss_cab: [stamp, (x, z, fixed) per antenna]).
      vertical_acceleration: the chassis IMU's [z_ddot] (m/s^2), when the model reads it
        (`model.ekf.EkfModel.reads_acceleration`).
    Output ports:
      joint: estimated [theta1, theta1_dot].
      body_pose: [x as measured, estimated z, estimated pitch].
      body_velocity: [x_dot as measured, estimated z_dot, estimated pitch_dot].
      state: the filter's state (`model.ekf.STATE`).
      covariance: its covariance, row-major (N^2).
      diagnostics: [measurements refused by the gate, world messages too late to apply].
    Abstract state: the filter's `model.ekf.Memory` (a new one at every update).
    """

    def __init__(self, model: ekf.EkfModel, P0: np.ndarray, delay_steps: int = 0):
        super().__init__()
        self._model, self._P0 = model, np.array(P0, dtype=float)
        self._first_index = -(int(delay_steps) + 1)
        self._joint = self.DeclareVectorInputPort("joint", 2)
        self._pose = self.DeclareVectorInputPort("body_pose", 3)
        self._velocity = self.DeclareVectorInputPort("body_velocity", 3)
        self._world = [self.DeclareVectorInputPort(
            sensor.name, 1 + (2 if sensor.kind == "laser" else 3 * sensor.antennas))
            for sensor in model.world]
        self._acceleration = (self.DeclareVectorInputPort("vertical_acceleration", 1)
                              if model.reads_acceleration else None)
        self._memory_index = self.DeclareAbstractState(AbstractValue.Make(
            ekf.initial_memory(model, self._first_index, np.zeros(ekf.N), np.eye(ekf.N),
                               np.zeros(len(ekf.IMU)))))
        ticket = {self.abstract_state_ticket(self._memory_index)}
        for name, size, calc in (("joint", 2, self._calc_joint),
                                 ("body_pose", 3, self._calc_pose),
                                 ("body_velocity", 3, self._calc_velocity),
                                 ("state", ekf.N, self._calc_state),
                                 ("covariance", ekf.N**2, self._calc_covariance),
                                 ("diagnostics", 2, self._calc_diagnostics)):
            self.DeclareVectorOutputPort(name, size, calc, prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(model.h, model.h / 2, self._update)

    @property
    def model(self) -> ekf.EkfModel:
        return self._model

    def _imu(self, context) -> np.ndarray:
        acceleration = (self._acceleration.Eval(context) if self._acceleration is not None
                        else [0.0])
        return np.concatenate([self._pose.Eval(context), self._velocity.Eval(context),
                               self._joint.Eval(context), acceleration])

    def initialize(self, context) -> None:
        """The prior at what the sensors read now, covariance P0: the pitch offset and the gyro
        biases at zero (`model.ekf.measured_prior`)."""
        imu = self._imu(context)
        x0 = np.zeros(ekf.N)
        x0[[ekf.Z, ekf.PITCH, ekf.Z_DOT, ekf.PITCH_DOT, ekf.THETA, ekf.THETA_DOT]] = imu[
            [1, 2, 4, 5, 6, 7]]
        context.get_mutable_abstract_state(self._memory_index).set_value(ekf.initial_memory(
            self._model, self._first_index, x0, self._P0, imu))

    def _newest(self, context) -> ekf.Step:
        return context.get_abstract_state(self._memory_index).get_value().steps[-1]

    def _calc_joint(self, context, output: BasicVector) -> None:
        x = self._newest(context).x
        output.SetFromVector([x[ekf.THETA], x[ekf.THETA_DOT]])

    def _calc_pose(self, context, output: BasicVector) -> None:
        step = self._newest(context)
        output.SetFromVector([step.imu[0], step.x[ekf.Z], step.x[ekf.PITCH]])

    def _calc_velocity(self, context, output: BasicVector) -> None:
        step = self._newest(context)
        output.SetFromVector([step.imu[3], step.x[ekf.Z_DOT], step.x[ekf.PITCH_DOT]])

    def _calc_state(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._newest(context).x)

    def _calc_covariance(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._newest(context).P.ravel())

    def _calc_diagnostics(self, context, output: BasicVector) -> None:
        memory = context.get_abstract_state(self._memory_index).get_value()
        output.SetFromVector([memory.rejected, memory.dropped])

    def _update(self, context, state) -> None:
        memory = context.get_abstract_state(self._memory_index).get_value()
        messages = [port.Eval(context) for port in self._world]
        state.get_mutable_abstract_state(self._memory_index).set_value(
            ekf.advance(self._model, memory, self._imu(context), messages))
