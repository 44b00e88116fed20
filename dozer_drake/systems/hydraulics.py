"""CylinderHydraulics: the lift cylinders' chamber pressures and their torque on joint 1."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model import compiled, physics, plant_rates
from dozer_drake.parameters import MachineParams
from dozer_drake.units import PA_PER_MPA


class CylinderHydraulics(LeafSystem):
    """Orifice flows (eqs. 5-8), chamber pressures (eqs. 9-10), force (11-12) and joint torque (2).

    The two identical cylinders are lumped as the paper does: one pair of chamber pressures, each
    cylinder fed half the valve flow, the torque of both summed.

    Input ports:
      opening: relative path openings [eps_PA, eps_PB, eps_AT, eps_BT] (from SpoolValve).
      joint_state: [theta1 (rad), theta1_dot (rad/s)].
    Output ports:
      joint_torque: torque of all cylinders on joint 1 (N m), friction and end stops included.
      pressures: [p_a, p_b] absolute chamber pressures (Pa).
      piston: [x (m from full retraction), x_dot (m/s)].
      cylinder_force: net axial force of one cylinder (N, positive extends).
      supply_pressure: the supply pressure p_s at the valve (Pa): constant, or with
        params.supply.flow_limited the pump's line pressure.
    With params.supply.flow_limited, a third state p_s (MPa) integrates the supply line
    (physics.supply_pressure_rate): the valve's flows see p_s instead of the constant
    cylinder.supply_pressure_pa, which is then the pump compensator's setting.
    Continuous state: [p_a, p_b] in MPa, because Drake's error control is absolute per state: in
    Pa, the pressures (of order 1e7) would be held to a relative accuracy far tighter than the
    other states', at many more steps.
    """

    def __init__(self, params: MachineParams):
        super().__init__()
        self._valve, self._cyl, self._arm = params.valve, params.cylinder, params.arm
        self._opening = self.DeclareVectorInputPort("opening", 4)
        self._joint_state = self.DeclareVectorInputPort("joint_state", 2)
        self._supply = params.supply if params.supply.flow_limited else None
        p_a, p_b = physics.holding_pressures(self._arm, self._cyl, 0.0, 1.0e6)
        pressures = [p_a, p_b] + ([self._cyl.supply_pressure_pa] if self._supply else [])
        self.DeclareContinuousState(BasicVector(np.array(pressures) / PA_PER_MPA), 0, 0,
                                    len(pressures))
        # The physics functions compiled (model.plant_rates, model.compiled): this system's
        # calcs run once per derivative evaluation, and in numpy they cost ~100 us each.
        valve, cyl, arm = (compiled.as_namedtuple(p) for p in (self._valve, self._cyl, self._arm))
        supply = compiled.as_namedtuple(params.supply)
        self._rates_kernel = compiled.plant_kernel(
            "hydraulic_rates", valve, cyl, supply, arm, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e6, 1e6,
            1e6, self._supply is not None)
        self._kernel_params = (valve, cyl, supply, arm)
        self._outputs_kernel = compiled.plant_kernel("cylinder_outputs", arm, cyl, 0.0, 0.0,
                                                     1e6, 1e6)
        self._arm_cyl = (arm, cyl)
        xc = {self.xc_ticket()}
        joint = {self.xc_ticket(), self._joint_state.ticket()}
        self.DeclareVectorOutputPort("joint_torque", 1, self._calc_joint_torque,
                                     prerequisites_of_calc=joint)
        self.DeclareVectorOutputPort("pressures", 2, self._calc_pressures,
                                     prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("piston", 2, self._calc_piston,
                                     prerequisites_of_calc={self._joint_state.ticket()})
        self.DeclareVectorOutputPort("cylinder_force", 1, self._calc_force,
                                     prerequisites_of_calc=joint)
        self.DeclareVectorOutputPort("supply_pressure", 1, self._calc_supply_pressure,
                                     prerequisites_of_calc=xc)

    def set_pressures(self, context, p_a_pa: float, p_b_pa: float) -> None:
        """Sets the chamber pressures (Pa) in this system's context (a flow-limited supply
        line starts at the compensator setting: the pump destroked, the valve closed)."""
        supply = [self._cyl.supply_pressure_pa] if self._supply else []
        context.SetContinuousState(np.array([p_a_pa, p_b_pa] + supply) / PA_PER_MPA)

    def _pressures_pa(self, context) -> np.ndarray:
        return context.get_continuous_state_vector().CopyToVector()[:2] * PA_PER_MPA

    def _supply_pressure_pa(self, context) -> float:
        if self._supply is None:
            return self._cyl.supply_pressure_pa
        return context.get_continuous_state_vector().GetAtIndex(2) * PA_PER_MPA

    def _calc_supply_pressure(self, context, output: BasicVector):
        output.SetAtIndex(0, self._supply_pressure_pa(context))

    def _outputs(self, context):
        """(x, x_dot, force, torque) of `plant_rates.cylinder_outputs`."""
        theta, theta_dot = self._joint_state.Eval(context).tolist()
        p_a, p_b = context.get_continuous_state_vector().CopyToVector().tolist()[:2]
        return self._outputs_kernel(*self._arm_cyl, theta, theta_dot, p_a * PA_PER_MPA,
                                    p_b * PA_PER_MPA)

    def _calc_joint_torque(self, context, output: BasicVector):
        output.SetAtIndex(0, self._outputs(context)[3])

    def _calc_pressures(self, context, output: BasicVector):
        output.SetFromVector(self._pressures_pa(context))

    def _calc_piston(self, context, output: BasicVector):
        theta, theta_dot = self._joint_state.Eval(context)
        output.SetFromVector(plant_rates.piston_state(self._arm, self._cyl, theta, theta_dot))

    def _calc_force(self, context, output: BasicVector):
        output.SetAtIndex(0, self._outputs(context)[2])

    def DoCalcTimeDerivatives(self, context, derivatives):
        # Python floats (tolist), not numpy scalars, and one call per read or write: this runs
        # on every derivative evaluation, where unpacking numpy arrays, float() and each call
        # into Drake (about 1 us) cost more than the kernel.
        openings = self._opening.Eval(context).tolist()
        theta, theta_dot = self._joint_state.Eval(context).tolist()
        state = context.get_continuous_state_vector().CopyToVector().tolist()
        p_a, p_b = state[0] * PA_PER_MPA, state[1] * PA_PER_MPA
        p_s = (state[2] * PA_PER_MPA if self._supply is not None
               else float(self._cyl.supply_pressure_pa))
        dp_a, dp_b, dp_s = self._rates_kernel(*self._kernel_params, *openings, theta, theta_dot,
                                              p_a, p_b, p_s, self._supply is not None)
        rates = [dp_a / PA_PER_MPA, dp_b / PA_PER_MPA]
        if self._supply is not None:
            rates.append(dp_s / PA_PER_MPA)
        derivatives.SetFromVector(rates)
