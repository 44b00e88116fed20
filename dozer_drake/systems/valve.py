"""SpoolValve: the lift valve's spool dynamics (paper eq. 4) and its four path openings (Fig. 3)."""

from __future__ import annotations

import math

from pydrake.systems.framework import BasicVector, LeafSystem

from dozer_drake.model import compiled, physics
from dozer_drake.parameters import ValveParams


class SpoolValve(LeafSystem):
    """Second-order spool position dynamics driven by the valve command.

    Input ports:
      command: valve command u (normalised, 1). Saturated to [-1, 1] like the valve driver does;
        a non-finite command raises, so that a NaN can never move the spool.
    Output ports:
      spool: spool position x_v (normalised) and rate x_v_dot (1/s).
      opening: relative openings [eps_PA, eps_PB, eps_AT, eps_BT] in [0, 1].
    Continuous state: [x_v, x_v_dot / natural_frequency_rad_s], default zero (valve centred);
    set it with `set_spool`. The rate is held in units of the natural frequency so that both
    states are of order one: Drake's error control is absolute per state, and x_v_dot in 1/s
    (up to ~60 at 10 Hz) set the step size of the whole machine, as pressures in Pa would:
    the trench took 6,866 steps for 4.2e-7 m of edge accuracy, 4,775 with the scaled rate
    (at accuracy 3e-5 instead of 1e-4; docs/_incoming/t19-speed.md).
    """

    def __init__(self, params: ValveParams):
        super().__init__()
        self._params = params
        # path_openings compiled (model.compiled): four np.interp calls cost ~20 us in numpy,
        # and the opening is evaluated once per derivative evaluation.
        self._tables = compiled.valve_tables(params)
        self._openings_kernel = compiled.plant_kernel("valve_openings", self._tables, 0.0)
        self._command = self.DeclareVectorInputPort("command", 1)
        self._rate_scale = params.natural_frequency_rad_s
        self.DeclareContinuousState(2)
        self.DeclareVectorOutputPort("spool", 2, self._calc_spool,
                                     prerequisites_of_calc={self.xc_ticket()})
        self.DeclareVectorOutputPort(
            "opening", 4, self._calc_opening, prerequisites_of_calc={self.xc_ticket()}
        )

    def set_spool(self, context, x_v: float, x_v_dot: float) -> None:
        """Sets the spool position x_v (normalised) and rate x_v_dot (1/s) in this system's
        context."""
        context.SetContinuousState([x_v, x_v_dot / self._rate_scale])

    def _spool(self, context) -> tuple[float, float]:
        """(x_v, x_v_dot (1/s)) from the state."""
        state = context.get_continuous_state_vector()
        return state.GetAtIndex(0), state.GetAtIndex(1) * self._rate_scale

    def _calc_spool(self, context, output: BasicVector):
        output.SetFromVector(self._spool(context))

    def _calc_opening(self, context, output: BasicVector):
        x_v = context.get_continuous_state_vector().GetAtIndex(0)
        output.SetFromVector(self._openings_kernel(self._tables, x_v))

    def DoCalcTimeDerivatives(self, context, derivatives):
        # Python floats and one call per read or write (item, CopyToVector, SetFromVector): this
        # runs on every derivative evaluation, where each call into Drake costs about 1 us.
        u = self._command.Eval(context).item(0)
        if not math.isfinite(u):
            raise RuntimeError(
                f"SpoolValve: non-finite valve command {u} at t={context.get_time()}")
        x_v, scaled_rate = context.get_continuous_state_vector().CopyToVector().tolist()
        x_v_dot = scaled_rate * self._rate_scale
        u = min(max(u, -1.0), 1.0)
        derivatives.SetFromVector([x_v_dot, physics.spool_acceleration(
            self._params, x_v, x_v_dot, u) / self._rate_scale])
