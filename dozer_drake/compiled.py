"""The prediction model compiled with numba: the same source, not a second copy of it.

`physics` and `prediction` functions are compiled as they are written: each is re-created over a
namespace in which the names it calls are bound to their compiled twins, and the machine
parameters are passed as namedtuples carrying the dataclasses' field and property names. The
numpy backend (`PredictionModel(backend="numpy")`) remains the reference the tests compare this
one against. Compiled code is cached on disk (numba's cache), so only the first run on a machine
pays the compile time.
"""

from __future__ import annotations

import dataclasses
import sys
import types
from collections import namedtuple

import numba
import numpy as np

from dozer_drake import parameters, physics, prediction
from dozer_drake.parameters import MachineParams

_PHYSICS = ["_positive_part", "_negative_part", "_smooth_ramp", "spool_acceleration",
            "smooth_opening", "signed_sqrt", "orifice_flow", "valve_flows", "limit_valve_flow",
            "chamber_volumes", "chamber_pressure_rates", "stribeck_friction", "end_stop_force",
            "cylinder_force", "cylinder_length", "moment_arm", "piston_position", "joint_torque",
            "gravity_torque", "joint_acceleration"]
_PREDICTION = ["lumped_dynamics", "_axpy", "rk4_sample"]
_NOT_INLINED = {"lumped_dynamics"}
_PROPERTIES = {parameters.ValveParams: ["flow_coefficient_m3_s_sqrt_pa"],
               parameters.CylinderParams: ["area_a_m2", "area_b_m2"],
               parameters.ArmParams: []}


def as_namedtuple(params):
    """A dataclass's numeric fields and derived properties as a namedtuple of floats/ints."""
    values = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)
              if isinstance(getattr(params, f.name), (int, float))}
    for name in _PROPERTIES[type(params)]:
        values[name] = getattr(params, name)
    cls = namedtuple(type(params).__name__ + "Values", list(values))
    return cls(**values)


def _compile_namespace() -> dict:
    # A registered module holds the twins, so that numba's disk cache can find them again.
    module = types.ModuleType("dozer_drake._compiled_twins")
    sys.modules[module.__name__] = module
    namespace = module.__dict__
    namespace.update({"np": np, "GRAVITY_M_S2": parameters.GRAVITY_M_S2,
                      "PA_PER_MPA": prediction.PA_PER_MPA})
    # The small physics functions are inlined into the model's dynamics (numba's IR inlining
    # removes the call and reference-counting overhead: 4x faster); the dynamics and the RK4
    # step stay functions of their own, or the kernel grows too large to compile quickly.
    for module, names in ((physics, _PHYSICS), (prediction, _PREDICTION)):
        for name in names:
            function = getattr(module, name)
            twin = types.FunctionType(function.__code__, namespace, name, function.__defaults__)
            inline = "never" if name in _NOT_INLINED else "always"
            namespace[name] = numba.njit(cache=True, inline=inline)(twin)
    return namespace


_NAMESPACE = _compile_namespace()
_rk4_sample = _NAMESPACE["rk4_sample"]


@numba.njit(cache=True)
def _rollout_directions(constants, x0, inputs, horizon, step, substeps, tau_ext, pitch, out):
    """out[j, k] = x_{k+1} of the rollout with u_j perturbed by i * COMPLEX_STEP.

    Before sample j the perturbation has no effect, so direction j starts from direction 0's
    (real) state there instead of repeating those samples."""
    nc = inputs.shape[0]
    for j in range(nc):
        if j == 0:
            x = (x0[0] + 0j, x0[1] + 0j, x0[2] + 0j, x0[3] + 0j, x0[4] + 0j, x0[5] + 0j)
        else:
            for k in range(min(j, horizon)):
                for i in range(6):
                    out[j, k, i] = out[0, k, i].real
            if j >= horizon:
                continue
            x = (out[0, j - 1, 0].real + 0j, out[0, j - 1, 1].real + 0j,
                 out[0, j - 1, 2].real + 0j, out[0, j - 1, 3].real + 0j,
                 out[0, j - 1, 4].real + 0j, out[0, j - 1, 5].real + 0j)
        for k in range(j, horizon):
            index = min(k, nc - 1)
            u = inputs[index] + (1j * 1.0e-30 if index == j else 0j)
            x = _rk4_sample(constants, x, u, tau_ext, pitch, step, substeps)
            for i in range(6):
                out[j, k, i] = x[i]


class CompiledRollout:
    """Compiled `PredictionModel.rollout_with_sensitivity` for one parameter set."""

    def __init__(self, params: MachineParams, smoothing):
        self._constants = prediction.model_constants(
            params, smoothing, as_namedtuple(params.valve), as_namedtuple(params.cylinder),
            as_namedtuple(params.arm))
        self._out = None
        # Compile (or load from the disk cache) now, not inside the first timed solve.
        self.rollout_with_sensitivity(np.zeros(6), np.zeros(2), 1, 1e-3, 1, 0.0, 0.0)

    def rollout_with_sensitivity(self, x0, inputs, horizon, step, substeps, tau_ext, pitch):
        nc = inputs.size
        if self._out is None or self._out.shape != (nc, horizon, 6):
            self._out = np.empty((nc, horizon, 6), dtype=complex)
        _rollout_directions(self._constants, x0, inputs, horizon, step, substeps,
                            float(tau_ext), float(pitch), self._out)
        values = self._out[0].real.copy()
        sensitivity = np.moveaxis(self._out.imag / prediction.COMPLEX_STEP, 0, -1)
        return values, sensitivity
