"""The prediction model with the rollout of a named backend: "numpy", the complex-step
reference, or "numba", the same functions compiled (`dozer_drake.model.compiled`).

A module of its own so that `prediction` does not import `compiled`, which is built from it.
"""

from __future__ import annotations

from dozer_drake.model.prediction import ModelSmoothing, PredictionModel
from dozer_drake.nmpc_settings import PredictionModelSettings
from dozer_drake.parameters import MachineParams

BACKENDS = ("numpy", "numba")


def smoothing_of(settings: PredictionModelSettings) -> ModelSmoothing:
    """The smoothing widths of the model's non-smooth terms, from its settings."""
    return ModelSmoothing(settings.friction_smoothing_m_s, settings.opening_smoothing,
                          settings.limit_valve_smoothing_pa)


def make_prediction_model(params: MachineParams, sample_time_s: float,
                          settings: PredictionModelSettings) -> PredictionModel:
    """`PredictionModel(params, sample_time_s, settings.substeps, smoothing)` whose
    `rollout_with_sensitivity` runs on `settings.backend` (nmpc.model: the substeps, the
    smoothing and the backend; the sample time is nmpc.timing's)."""
    if settings.backend not in BACKENDS:
        raise ValueError(f"PredictionModelSettings.backend = {settings.backend!r}: accepted "
                         "'numpy' or 'numba'")
    smoothing = smoothing_of(settings)
    rollout = None
    if settings.backend == "numba":
        # Imported here: numba and the compiled kernels (loaded from the disk cache, or
        # compiled) only when asked for.
        from dozer_drake.model.compiled import CompiledRollout

        rollout = CompiledRollout(params, smoothing)
    return PredictionModel(params, sample_time_s, settings.substeps, smoothing, rollout)
