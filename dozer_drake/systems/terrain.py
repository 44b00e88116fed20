"""The terrain systems (the paper's future work, Sec. VI): `TerrainBodyMotion`, the body's
motion following the ground its blade cut, and `TerrainPreviewer`, the previewer that predicts
pitch and elevation from that ground instead of eq. 17's constant rates. The ground, track and
undercarriage model they use is dozer_drake.model.ground.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from dozer_drake.model.ground import GroundGrid, cut_ground, predict_body_poses, suspension_rates
from dozer_drake.parameters import UndercarriageParams
from dozer_drake.reference import DesiredElevation
from dozer_drake.systems.previewer import ReferencePreviewer


class TerrainBodyMotion(LeafSystem):
    """The vehicle body riding on the ground that its blade cut: a drop-in for BodyMotionSource.

    x = x0 + speed t; z and pitch follow `track_pose` on the current ground through the
    undercarriage filter. The ground is cut every `cut_period_s` from the blade edge's path.

    Input ports:
      edge_position: [x, z] of the blade edge in the world (m), from BladeEdgeSensor.
    Output ports:
      pose, velocity, acceleration: the body's [x, z, pitch] and rates (as BodyMotionSource).
      ground: the ground heights on the grid (m).
    Continuous state: [z, z_dot, pitch, pitch_dot]. Discrete state: the ground heights and the
    edge's last [x, z].
    """

    def __init__(self, grid: GroundGrid, initial_heights, track_length_m: float, speed_m_s: float,
                 x0_m: float, frequency_rad_s: float, damping: float, cut_period_s: float = 0.01):
        super().__init__()
        self.grid = grid
        self.track_length_m = float(track_length_m)
        self.speed_m_s, self.x0_m = float(speed_m_s), float(x0_m)
        self.frequency_rad_s, self.damping = float(frequency_rad_s), float(damping)
        self._edge_position = self.DeclareVectorInputPort("edge_position", 2)
        self.DeclareContinuousState(4)
        self._ground_index = self.DeclareDiscreteState(np.asarray(initial_heights, dtype=float))
        self._edge_index = self.DeclareDiscreteState(2)
        self.DeclarePeriodicDiscreteUpdateEvent(cut_period_s, 0.0, self._cut)
        state = {self.xc_ticket(), self.time_ticket()}
        ground = {self.discrete_state_ticket(self._ground_index)}
        # The rates once per evaluation: the acceleration output (the body driver's, read on
        # every derivative evaluation) and the derivatives both need them.
        self._rates_entry = self.DeclareCacheEntry(
            "suspension rates", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(4)),
                                              calc=self._calc_rates),
            prerequisites_of_calc=state | ground)
        self.DeclareVectorOutputPort("pose", 3, self._calc_pose, prerequisites_of_calc=state)
        self.DeclareVectorOutputPort("velocity", 3, self._calc_velocity,
                                     prerequisites_of_calc=state)
        self.DeclareVectorOutputPort("acceleration", 3, self._calc_acceleration,
                                     prerequisites_of_calc={self._rates_entry.ticket()})
        self.DeclareVectorOutputPort("ground", grid.n, self._calc_ground,
                                     prerequisites_of_calc=ground)

    def heights(self, context) -> np.ndarray:
        return context.get_discrete_state(self._ground_index).CopyToVector()

    def initialize(self, context, body_pose, body_velocity, edge_position) -> None:
        """Sets the body's [z, z_dot, pitch, pitch_dot] from its [x, z, pitch] pose and rates at
        t = 0 (x and x_dot are x0_m and speed_m_s; a scenario's come from
        `build.scenario_physics.initial_conditions`) and remembers the edge's start [x, z] for
        the first cut."""
        _, z, pitch = body_pose
        _, z_dot, pitch_dot = body_velocity
        context.SetContinuousState([z, z_dot, pitch, pitch_dot])
        context.SetDiscreteState(self._edge_index, np.asarray(edge_position, dtype=float))

    def _x(self, context) -> float:
        return self.x0_m + self.speed_m_s * context.get_time()

    def _cut(self, context, discrete_state):
        edge = self._edge_position.Eval(context)
        last = context.get_discrete_state(self._edge_index).CopyToVector()
        heights = cut_ground(self.grid, self.heights(context), last, edge)
        discrete_state.get_mutable_vector(self._ground_index).SetFromVector(heights)
        discrete_state.get_mutable_vector(self._edge_index).SetFromVector(edge)

    def _calc_rates(self, context, value: AbstractValue):
        value.set_value(suspension_rates(
            self.grid, self.heights(context), self.track_length_m, self.frequency_rad_s,
            self.damping, self._x(context), context.get_continuous_state_vector().CopyToVector()))

    def _rates(self, context) -> np.ndarray:
        return self._rates_entry.Eval(context)

    def _calc_pose(self, context, output: BasicVector):
        z, _, pitch, _ = context.get_continuous_state_vector().CopyToVector()
        output.SetFromVector([self._x(context), z, pitch])

    def _calc_velocity(self, context, output: BasicVector):
        _, z_dot, _, pitch_dot = context.get_continuous_state_vector().CopyToVector()
        output.SetFromVector([self.speed_m_s, z_dot, pitch_dot])

    def _calc_acceleration(self, context, output: BasicVector):
        rates = self._rates(context)
        output.SetFromVector([0.0, rates[1], rates[3]])

    def _calc_ground(self, context, output: BasicVector):
        output.SetFromVector(self.heights(context))

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetFromVector(self._rates(context))


class TerrainPreviewer(ReferencePreviewer):
    """The terrain-aware previewer: the body's pose over the horizon is predicted from the ground
    already cut under the tracks' path (`predict_body_poses`), not extrapolated by eq. (17).

    It predicts with the controller's own undercarriage (its tracks, and their natural
    frequency and damping) on the ground grid of the TerrainBodyMotion it reads.

    Input ports (besides ReferencePreviewer's): ground: the ground heights on the grid (m),
    from TerrainBodyMotion.
    """

    def __init__(self, arm, desired: DesiredElevation, sample_time_s: float, horizon: int,
                 ik_iterations: int, grid: GroundGrid, undercarriage: UndercarriageParams,
                 measurement_age_s: float = 0.0, dead_time_s: float = 0.0):
        self.grid = grid
        self.track_length_m = float(undercarriage.track_length_m)
        self.frequency_rad_s = float(2 * np.pi * undercarriage.frequency_hz)
        self.damping = float(undercarriage.damping)
        super().__init__(arm, desired, sample_time_s, horizon, ik_iterations, measurement_age_s,
                         dead_time_s)
        self._ground = self.DeclareVectorInputPort("ground", grid.n)

    def predicted_poses(self, context, pose, velocity, offsets) -> np.ndarray:
        heights = self._ground.Eval(context)
        state = [pose[1], velocity[1], pose[2], velocity[2]]
        return predict_body_poses(self.grid, heights, self.track_length_m,
                                  self.frequency_rad_s, self.damping, state, pose[0],
                                  velocity[0], offsets)
