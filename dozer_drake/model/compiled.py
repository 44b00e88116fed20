"""The prediction model compiled with numba: the same source, not a second copy of it.

Every module-level function of `physics` and `prediction` is re-created over a namespace in which
the names it calls are bound to their compiled twins; numba compiles a twin only when compiled
code calls it, so the functions that only the plant or the numpy model use are never compiled.
The machine parameters are passed as namedtuples carrying the dataclasses' numeric fields and
their properties.

The sensitivities here are forward sensitivities in real arithmetic, propagated through every
stage of the ETD-RK4 step with the analytic Jacobian `prediction.lumped_jacobian` (the chain
rule over the physics functions' derivative twins) and the limit valves' relaxation rates'
partials (`prediction.limit_relaxation_partials`). The numpy model (`PredictionModel` without
a compiled rollout) computes the same derivatives by complex-step differentiation instead: two
independent methods, which the tests compare to 1e-9.

Compiled code is cached on disk (numba's cache), so that only the first run compiles, in a user
cache folder rather than the package (which may be read-only): `DOZER_DRAKE_CACHE_DIR` if set,
else `$XDG_CACHE_HOME/dozer_drake` or `~/.cache/dozer_drake`, in a sub-folder named by the
digest of the sources the kernels are compiled from. numba's own freshness check looks only at a
function's own source file, not at the functions it calls; keyed by the digest, a kernel
compiled from other sources is never loaded, and none needs deleting.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import os
import sys
import types
from collections import namedtuple
from pathlib import Path

import numba
import numpy as np

from dozer_drake import parameters, units
from dozer_drake.model import flow_gain, physics, plant_rates, prediction, tracking_cost
from dozer_drake.parameters import MachineParams

_COMPILED_MODULES = (physics, prediction, plant_rates)
"""The modules whose functions are compiled as they are written (all of them)."""
_SOURCES = (physics, prediction, plant_rates, tracking_cost, parameters, units)
"""Every module the compiled code is built from (this one aside)."""


def module_functions(module) -> list[str]:
    """The names of the functions defined in `module` (not imported into it), in order."""
    return [name for name, value in vars(module).items()
            if isinstance(value, types.FunctionType) and value.__module__ == module.__name__]


def _numeric_fields(cls) -> list[str]:
    """A parameter dataclass's numeric fields (from its defaults) and derived properties."""
    defaults = cls()
    names = [f.name for f in dataclasses.fields(cls)
             if isinstance(getattr(defaults, f.name), (int, float))]
    return names + [name for name in dir(cls) if isinstance(getattr(cls, name), property)]


# One namedtuple type per parameter class, defined at import under a stable module-level name:
# numba keys its disk cache on the argument types, so they must be the same in every process.
ValveValues = namedtuple("ValveValues", _numeric_fields(parameters.ValveParams))
CylinderValues = namedtuple("CylinderValues", _numeric_fields(parameters.CylinderParams))
ArmValues = namedtuple("ArmValues", _numeric_fields(parameters.ArmParams))
SupplyValues = namedtuple("SupplyValues", _numeric_fields(parameters.SupplyParams))
_VALUES = {parameters.ValveParams: ValveValues, parameters.CylinderParams: CylinderValues,
           parameters.ArmParams: ArmValues, parameters.SupplyParams: SupplyValues}
TableValues = namedtuple("TableValues", ["spool_position", "opening"])
"""An OpeningTable's breakpoints and openings as float arrays."""
ValveTables = namedtuple("ValveTables", ["table_pa", "table_pb", "table_at", "table_bt"])
"""A ValveParams' four opening tables (TableValues), what `physics.path_openings` reads."""


def as_namedtuple(params):
    """A parameter dataclass's numeric fields and derived properties as a namedtuple."""
    cls = _VALUES[type(params)]
    return cls(**{name: getattr(params, name) for name in cls._fields})


def valve_tables(valve: parameters.ValveParams) -> ValveTables:
    """The valve's opening tables as `ValveTables`, for the compiled `physics.path_openings`."""
    return ValveTables(*[TableValues(np.array(t.spool_position, dtype=float),
                                     np.array(t.opening, dtype=float))
                         for t in (valve.table_pa, valve.table_pb, valve.table_at,
                                   valve.table_bt)])


def source_digest() -> str:
    """sha256 of the sources the compiled code is built from, this module's included."""
    files = [module.__file__ for module in _SOURCES] + [__file__]
    return hashlib.sha256(b"".join(Path(f).read_bytes() for f in files)).hexdigest()


def cache_folder() -> Path:
    """Where numba's disk cache of these sources lives (see the module docstring)."""
    root = os.environ.get("DOZER_DRAKE_CACHE_DIR")
    if not root:
        user_cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        root = Path(user_cache) / "dozer_drake"
    return Path(root) / source_digest()


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return os.access(folder, os.W_OK)
    except OSError:
        return False


CACHE_FOLDER = cache_folder()
# Without a writable cache folder nothing is cached: numba would otherwise fall back to the
# package's __pycache__ or its own user-wide folder.
_CACHE = _writable(CACHE_FOLDER)

# Division by zero gives inf/nan as in numpy (the reference backend) instead of a raised
# exception, which also removes a zero check from every division. Of fast-math, LLVM may
# contract (fused multiply-add), use reciprocals, ignore the sign of zero and reassociate; it
# may not assume that no NaN or inf occurs, so a diverging rollout still yields them
# (reassociation could in principle fold one away, as in (x + y) - y, which is why every plan
# is checked for finiteness before it is applied).
_JIT = {"cache": _CACHE, "error_model": "numpy",
        "fastmath": {"contract", "arcp", "nsz", "reassoc"}}


def _njit(**options):
    """numba.njit with this module's options, its disk cache in CACHE_FOLDER. numba picks a
    function's cache folder when caching is enabled on it, here at decoration, from its global
    setting: that is set for our decorations only and restored after, for other libraries."""
    def decorate(function):
        saved = numba.config.CACHE_DIR
        numba.config.CACHE_DIR = str(CACHE_FOLDER)
        try:
            return numba.njit(**_JIT, **options)(function)
        finally:
            numba.config.CACHE_DIR = saved
    return decorate


def _compile_namespace() -> dict:
    # A registered module holds the twins, so that numba's disk cache can find them again.
    module = types.ModuleType("dozer_drake._compiled_twins")
    sys.modules[module.__name__] = module
    namespace = module.__dict__
    for source in _COMPILED_MODULES:  # the constants and modules (numpy) the functions read
        namespace.update({name: value for name, value in vars(source).items()
                          if isinstance(value, (int, float, types.ModuleType))
                          and not isinstance(value, bool) and not name.startswith("__")})
    # Every twin is inlined where it is called: numba's IR inlining removes the call, the
    # copying of the parameter namedtuples and reference counting. `_rollout_forward` keeps
    # the kernel small by calling the Jacobian once.
    inline = _njit(inline="always")
    for source in _COMPILED_MODULES:
        for name in module_functions(source):
            function = getattr(source, name)
            twin = types.FunctionType(function.__code__, namespace, name, function.__defaults__,
                                      function.__closure__)
            twin.__kwdefaults__ = function.__kwdefaults__
            namespace[name] = inline(twin)
    return namespace


_NAMESPACE = _compile_namespace()
compiled_tracking_cost = _njit()(tracking_cost.tracking_cost_and_gradient)
"""tracking_cost.tracking_cost_and_gradient, compiled."""
_lumped_jacobian = _NAMESPACE["lumped_jacobian"]
_limit_relaxation_partials = _NAMESPACE["limit_relaxation_partials"]
_etd_weights = _NAMESPACE["etd_weights"]
_etd_weights_slope = _NAMESPACE["etd_weights_slope"]
_etd_half = _NAMESPACE["_etd_half"]
_etd_third = _NAMESPACE["_etd_third"]
_etd_combine = _NAMESPACE["_etd_combine"]
_etd_rk4_sample = _NAMESPACE["etd_rk4_sample"]


STATE_COLUMNS = 6
"""The sensitivity columns d x / d x0 that `_rollout_forward` puts first when asked."""

_WORK_ARRAYS = 8
"""The scratch arrays of `_rollout_forward`: jac, sens, the stage's sens, dN at the four
stages, d lambda / dq."""


@_njit(inline="always")
def _stage(constants, y, u, tau_ext, pitch, lam_a, lam_b, y_sens, lam_sens, active, jac,
           n_sens):
    """N(y) = f(y) + lambda y at one stage (`prediction._nonlinear_part`) and its sensitivities
    n_sens = (A + diag(lambda)) y_sens + B e_(active-1) + y d lambda / dq over the columns
    0..active-1, the last of them the acting input's (the inputs after it have not acted yet:
    theirs are zero). lambda is the step's (frozen at its start: lam_sens its sensitivity)."""
    rates = _lumped_jacobian(constants, y[0], y[1], y[2], y[3], y[4], y[5], u, tau_ext, pitch,
                             jac)
    for i in range(6):
        for j in range(active):
            total = 0.0
            for m in range(6):
                total += jac[i, m] * y_sens[m, j]
            n_sens[i, j] = total
        n_sens[i, active - 1] += jac[i, 6]
    for j in range(active):
        n_sens[2, j] += lam_a * y_sens[2, j] + y[2] * lam_sens[0, j]
        n_sens[3, j] += lam_b * y_sens[3, j] + y[3] * lam_sens[1, j]
    return (rates[0], rates[1], rates[2] + lam_a * y[2], rates[3] + lam_b * y[3], rates[4],
            rates[5])


@_njit(inline="always")
def _half_sens(sens, x, n, n_sens, h, weights, slopes, lam_sens, columns, out):
    """d/dq of `prediction._etd_half(x, n)` into out; weights and slopes per pressure
    (`etd_weights`, `etd_weights_slope` of z = -lambda h, dz/dq = -h d lambda / dq)."""
    for i in (0, 1, 4, 5):
        for j in range(columns):
            out[i, j] = sens[i, j] + 0.5 * h * n_sens[i, j]
    for r in range(2):
        i, w, s = 2 + r, weights[r], slopes[r]
        for j in range(columns):
            dz = -h * lam_sens[r, j]
            out[i, j] = (w[1] * sens[i, j] + s[1] * dz * x[i]
                         + h * (w[2] * n_sens[i, j] + s[2] * dz * n[i]))


@_njit(inline="always")
def _third_sens(sens, x, n1, nb, n1_sens, nb_sens, h, weights, slopes, lam_sens, columns, out):
    """d/dq of `prediction._etd_third(x, n1, nb)` into out."""
    for i in (0, 1, 4, 5):
        for j in range(columns):
            out[i, j] = sens[i, j] + h * nb_sens[i, j]
    for r in range(2):
        i, w, s = 2 + r, weights[r], slopes[r]
        inner = (w[1] - 1.0) * n1[i] + 2.0 * nb[i]
        for j in range(columns):
            dz = -h * lam_sens[r, j]
            out[i, j] = (w[0] * sens[i, j] + s[0] * dz * x[i]
                         + h * (s[2] * dz * inner
                                + w[2] * (s[1] * dz * n1[i] + (w[1] - 1.0) * n1_sens[i, j]
                                          + 2.0 * nb_sens[i, j])))


@_njit(inline="always")
def _combine_sens(sens, x, n1, na, nb, nc, k1, k2, k3, k4, h, weights, slopes, lam_sens,
                  columns):
    """sens becomes d/dq of `prediction._etd_combine` (k1..k4: dN at the four stages)."""
    for i in (0, 1, 4, 5):
        for j in range(columns):
            sens[i, j] += h / 6.0 * (k1[i, j] + 2.0 * k2[i, j] + 2.0 * k3[i, j] + k4[i, j])
    for r in range(2):
        i, w, s = 2 + r, weights[r], slopes[r]
        middle = na[i] + nb[i]
        for j in range(columns):
            dz = -h * lam_sens[r, j]
            sens[i, j] = (w[0] * sens[i, j] + s[0] * dz * x[i]
                          + h * (s[3] * dz * n1[i] + w[3] * k1[i, j]
                                 + 2.0 * (s[4] * dz * middle + w[4] * (k2[i, j] + k3[i, j]))
                                 + s[5] * dz * nc[i] + w[5] * k4[i, j]))


@_njit()
def _rollout_forward(constants, x0, inputs, horizon, step, substeps, tau_ext, pitch, states,
                     sens_out, work, first):
    """The ETD-RK4 rollout of `prediction.etd_rk4_sample` with forward sensitivities propagated
    stage by stage through the analytic Jacobian (`prediction.lumped_jacobian`) and the
    relaxation rates' partials (`prediction.limit_relaxation_partials`: lambda, frozen at
    each step's start, depends on that state, so the weights do too): real arithmetic, no
    allocation. The sensitivity columns are d x / d x0_i for the `first` (0 or 6) leading
    ones, then d x / d u_j. work holds scratch arrays (`_WORK_ARRAYS`): jac (6 x 7), then
    sens, the stage's sens, dN at the four stages, d lambda / dq (two rows), each
    6 x (first + nc).

    The four stages run as one loop over a single call of `_stage`, inlined: inlining saves
    passing the parameter namedtuples on every call, and a single call site keeps the kernel
    small, hence quick to compile."""
    nc = inputs.shape[0]
    width = first + nc
    jac = work[0, :, :7]
    sens, y_sens = work[1, :, :width], work[2, :, :width]
    k_stages = work[3:7, :, :width]  # dN at the four stages
    lam_sens = work[7, :2, :width]
    sens[:, :] = 0.0
    for i in range(first):
        sens[i, i] = 1.0
    x = (x0[0], x0[1], x0[2], x0[3], x0[4], x0[5])
    h = step
    for k in range(horizon):
        index = min(k, nc - 1)
        columns = first + index + 1
        u = inputs[index]
        for _ in range(substeps):
            lam_a, lam_b, (a_theta, a_p), (b_theta, b_p) = _limit_relaxation_partials(
                constants, x[0], x[2], x[3], h)
            for j in range(columns):
                lam_sens[0, j] = a_theta * sens[0, j] + a_p * sens[2, j]
                lam_sens[1, j] = b_theta * sens[0, j] + b_p * sens[3, j]
            weights = (_etd_weights(-lam_a * h), _etd_weights(-lam_b * h))
            slopes = (_etd_weights_slope(-lam_a * h), _etd_weights_slope(-lam_b * h))
            n1 = na = nb = n_c = rates = x
            for i_stage in range(4):
                if i_stage == 0:
                    y, y_in = x, sens
                elif i_stage < 3:  # a, then b: half a step with N of the stage before
                    y = _etd_half(x, rates, h, weights[0], weights[1])
                    _half_sens(sens, x, rates, k_stages[i_stage - 1], h, weights, slopes,
                               lam_sens, columns, y_sens)
                    y_in = y_sens
                else:
                    y = _etd_third(x, n1, nb, h, weights[0], weights[1])
                    _third_sens(sens, x, n1, nb, k_stages[0], k_stages[2], h, weights, slopes,
                                lam_sens, columns, y_sens)
                    y_in = y_sens
                rates = _stage(constants, y, u, tau_ext, pitch, lam_a, lam_b, y_in, lam_sens,
                               columns, jac, k_stages[i_stage])
                if i_stage == 0:
                    n1 = rates
                elif i_stage == 1:
                    na = rates
                elif i_stage == 2:
                    nb = rates
                else:
                    n_c = rates
            k1, k2, k3, k4 = k_stages[0], k_stages[1], k_stages[2], k_stages[3]
            _combine_sens(sens, x, n1, na, nb, n_c, k1, k2, k3, k4, h, weights, slopes,
                          lam_sens, columns)
            x = _etd_combine(x, h, n1, na, nb, n_c, weights[0], weights[1])
        for i in range(6):
            states[k, i] = x[i]
            for j in range(width):
                sens_out[k, i, j] = sens[i, j]


@_njit()
def _rollout_values(constants, x0, inputs, horizon, step, substeps, tau_ext, pitch, states):
    """The states of `_rollout_forward` without sensitivities (`prediction.etd_rk4_sample`)."""
    nc = inputs.shape[0]
    x = (x0[0], x0[1], x0[2], x0[3], x0[4], x0[5])
    for k in range(horizon):
        x = _etd_rk4_sample(constants, x, inputs[min(k, nc - 1)], tau_ext, pitch, step, substeps)
        for i in range(6):
            states[k, i] = x[i]


class CompiledRollout:
    """Compiled `PredictionModel.rollout_with_sensitivity` for one parameter set and smoothing
    (`dozer_drake.model.backends.make_prediction_model` hands it to the model)."""

    backend = "numba"

    def __init__(self, params: MachineParams, smoothing):
        self._constants = prediction.model_constants(
            params, smoothing, as_namedtuple(params.valve), as_namedtuple(params.cylinder),
            as_namedtuple(params.arm))
        self._buffers = {}
        self._kernel = _rollout_forward
        # Compile (or load from the disk cache) now, not inside the first timed solve.
        arguments = self._arguments(np.zeros(6), np.zeros(2), 1, 1e-3, 1, 0.0, 0.0, 0)
        _rollout_forward(*arguments)
        # Every call passes arguments of these same types, so the compiled overload is called
        # directly, without the dispatcher resolving the nested parameter namedtuples' types on
        # every call.
        signature = tuple(numba.typeof(argument) for argument in arguments)
        self._kernel = _rollout_forward.overloads[signature].entry_point
        values_arguments = arguments[:8] + (arguments[8],)
        _rollout_values(*values_arguments)
        self._values_kernel = _rollout_values.overloads[tuple(
            numba.typeof(argument) for argument in values_arguments)].entry_point

    def with_flow_gain(self, gain: float) -> "CompiledRollout":
        """This rollout with its valve's flow times `gain` (`model.flow_gain.with_flow_gain`):
        the same kernels and buffers, other constants of the same types."""
        scaled = copy.copy(self)
        scaled._constants = flow_gain.with_flow_gain(self._constants, gain)
        return scaled

    def _arguments(self, x0, inputs, horizon, step, substeps, tau_ext, pitch, first):
        inputs = np.ascontiguousarray(inputs, dtype=float).ravel()
        width = first + inputs.size
        key = (horizon, width)
        if key not in self._buffers:
            self._buffers[key] = (np.empty((horizon, 6)), np.empty((horizon, 6, width)),
                                  np.empty((_WORK_ARRAYS, 6, max(width, 7))))
        states, sensitivity, work = self._buffers[key]
        return (self._constants, np.ascontiguousarray(x0, dtype=float).ravel(), inputs,
                int(horizon), float(step), int(substeps), float(tau_ext), float(pitch), states,
                sensitivity, work, int(first))

    def _run(self, x0, inputs, horizon, step, substeps, tau_ext, pitch, first):
        arguments = self._arguments(x0, inputs, horizon, step, substeps, tau_ext, pitch, first)
        self._kernel(*arguments)
        return arguments[8].copy(), arguments[9].copy()

    def rollout(self, x0, inputs, horizon, step, substeps, tau_ext, pitch):
        """States (horizon x 6) only."""
        arguments = self._arguments(x0, inputs, horizon, step, substeps, tau_ext, pitch, 0)
        self._values_kernel(*arguments[:9])
        return arguments[8].copy()

    def rollout_with_sensitivity(self, x0, inputs, horizon, step, substeps, tau_ext, pitch):
        """States (horizon x 6) and d x_k / d u_j (horizon x 6 x Nc)."""
        return self._run(x0, inputs, horizon, step, substeps, tau_ext, pitch, 0)

    def rollout_with_state_sensitivity(self, x0, inputs, horizon, step, substeps, tau_ext,
                                       pitch):
        """States (horizon x 6), d x_k / d u_j (horizon x 6 x Nc) and d x_k / d x0
        (horizon x 6 x 6), from one rollout."""
        states, sensitivity = self._run(x0, inputs, horizon, step, substeps, tau_ext, pitch,
                                        STATE_COLUMNS)
        return states, sensitivity[:, :, STATE_COLUMNS:], sensitivity[:, :, :STATE_COLUMNS]


def plant_kernel(name: str, *arguments):
    """The compiled twin of `plant_rates.<name>` for arguments of the types of these (compiled,
    or loaded from the disk cache, now), as the overload's entry point: a call from Python then
    skips the dispatcher's typing of the parameter namedtuples, which costs more than the
    kernel. Every later call must pass arguments of these same types (floats as floats)."""
    dispatcher = _NAMESPACE[name]
    dispatcher(*arguments)
    return dispatcher.overloads[tuple(numba.typeof(a) for a in arguments)].entry_point
