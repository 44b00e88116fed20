"""The OCP's solver backends, chosen by name (scenario.Nmpc.solver)."""

from __future__ import annotations

from dozer_drake.control.ocp import Ocp, OcpBackend
from dozer_drake.errors import ConfigurationError

DRAKE_SOLVERS = ("snopt", "ipopt")
"""Through Drake's MathematicalProgram (control.drake_backend)."""
RTI_SOLVERS = ("rti",)
"""The real-time iteration: Gauss-Newton QPs through MathematicalProgram (control.rti_backend)."""
CASADI_SOLVERS = ("casadi-ipopt", "casadi-ipopt-mx", "casadi-sqp-gn", "casadi-sqp-gn-jit")
"""control.casadi_backend.VARIANTS (needs the `casadi` extra)."""
ACADOS_SOLVERS = ("acados-rti", "acados-sqp")
"""control.acados_backend.NLP_SOLVERS (needs the `acados` extra)."""
PEER_SOLVERS = CASADI_SOLVERS + ACADOS_SOLVERS
"""The benchmark's peers, optional extras."""
SOLVERS = DRAKE_SOLVERS + RTI_SOLVERS + PEER_SOLVERS


def _missing_extra(solver: str, package: str, extra: str, error: ModuleNotFoundError):
    return ConfigurationError(f"Nmpc.solver = {solver!r} needs {package} ({error.name} is not "
                      f"installed): pip install 'dozer_drake[{extra}]'")


def counts_iterations(solver: str) -> bool:
    """True if a solver's records count its own iterations (the CasADi and acados peers, whose
    model runs inside the solver), False if they count model rollouts (OcpBackend)."""
    return solver in CASADI_SOLVERS or solver in ACADOS_SOLVERS


def make_backend(settings, ocp: Ocp, model) -> OcpBackend:
    """The backend of settings.solver for this OCP and prediction model (whose constants and
    discretisation a symbolic backend rebuilds its model from)."""
    if settings.solver in DRAKE_SOLVERS:
        from dozer_drake.control.drake_backend import DrakeNlpBackend

        return DrakeNlpBackend(ocp, settings)
    if settings.solver in RTI_SOLVERS:
        from dozer_drake.control.rti_backend import RtiBackend

        return RtiBackend(ocp, settings)
    if settings.solver in CASADI_SOLVERS:
        try:
            from dozer_drake.control.casadi_backend import CasadiBackend
        except ModuleNotFoundError as error:
            raise _missing_extra(settings.solver, "CasADi", "casadi", error) from error
        return CasadiBackend(ocp, model, settings)
    if settings.solver in ACADOS_SOLVERS:
        try:
            from dozer_drake.control.acados_backend import AcadosBackend

            return AcadosBackend(ocp, model, settings)
        except ModuleNotFoundError as error:
            raise _missing_extra(settings.solver, "acados", "acados", error) from error
    raise ConfigurationError(f"Nmpc.solver = {settings.solver!r} is invalid: accepted "
                     f"{', '.join(repr(s) for s in SOLVERS)}")
