"""SoilCuttingLoad: the soil's cutting force on the blade edge, growing with the depth of cut
(the law and its parameters: dozer_drake.model.cutting, dozer_drake.parameters.SoilParams; the
original ground: dozer_drake.scenario.GroundProfile)."""

from __future__ import annotations

from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model.cutting import cut_depth, cutting_force
from dozer_drake.parameters import SoilParams
from dozer_drake.scenario import GroundProfile


class SoilCuttingLoad(LeafSystem):
    """The soil's cutting force on the blade edge (`cutting_force` at the depth of `cut_depth`
    below the original `ground`).

    Feed its edge_force to EdgeForceToGeneralized in place of the constant edge load. Both
    outputs depend directly on the inputs; the edge position comes from the plant's state, which
    does not depend on the plant's inputs, so there is no algebraic loop.

    Input ports:
      edge_position: [x, z] of the blade edge in the world (m; BladeEdgeSensor).
      body_velocity: [x_dot, z_dot, pitch_dot] of the body (m/s, rad/s; BodyMotionSource);
        x_dot is the forward speed.
    Output ports:
      edge_force: [f_x, f_z] world-frame force on the edge (N).
      cut_depth: [depth] of the edge below the original ground (m).
    """

    def __init__(self, params: SoilParams, ground: GroundProfile):
        super().__init__()
        self._params, self._ground = params, ground
        self._edge_position = self.DeclareVectorInputPort("edge_position", 2)
        self._body_velocity = self.DeclareVectorInputPort("body_velocity", 3)
        self.DeclareVectorOutputPort("edge_force", 2, self._calc_force)
        self.DeclareVectorOutputPort("cut_depth", 1, self._calc_depth)

    def _depth(self, context) -> float:
        x, z = self._edge_position.Eval(context)
        return float(cut_depth(self._ground, x, z))

    def _calc_force(self, context, output: BasicVector):
        speed = self._body_velocity.Eval(context)[0]
        output.SetFromVector(cutting_force(self._params, self._depth(context), speed))

    def _calc_depth(self, context, output: BasicVector):
        output.SetAtIndex(0, self._depth(context))
