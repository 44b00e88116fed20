"""What a run's faults did, from its logs: the fault kinds the controller flagged, when, how
long it held the valve in its safe state, whether it recovered, and the outcome named
(`fault_metrics`, merged into metrics.json)."""

from __future__ import annotations

import numpy as np

from dozer_drake.systems.input_monitor import CODE_NAMES, INVALID, OK

RESUMED_BAND_M = 0.002
"""Tracking has resumed once the world error is back inside this band (m): above every shipped
NMPC scenario's own maximum without faults (trench 1.37 mm)."""


def _after(t: np.ndarray, mask: np.ndarray) -> float | None:
    return float(t[np.argmax(mask)]) if np.any(mask) else None


def fault_outcome(safe_s: float, safe_at_end: bool, driver_centred_s: float | None,
                  coasted: bool, flagged: bool, driver_plan_s: float | None = None) -> str:
    """The run's outcome named: the controller's safe state (and whether it left it), the
    valve driver's watchdog centring a command the controller still sends, the valve driver
    playing its plan past a message lost, late or refused, the input coasted and resumed,
    flagged only, or nothing seen."""
    if safe_s > 0:
        return "safe state to the end" if safe_at_end else "safe state, recovered"
    if driver_centred_s is not None:
        return "valve driver centred"
    if driver_plan_s is not None:
        return "valve driver played its plan"
    if coasted:
        return "coasted, recovered"
    return "flagged, tracked" if flagged else "not flagged"


def fault_metrics(t: np.ndarray, fault: np.ndarray, world_error: np.ndarray,
                  command: np.ndarray, driver_command: np.ndarray | None,
                  names: list[str], driver_element: np.ndarray | None = None) -> dict:
    """fault: the controller's fault log (`FaultSupervisor`'s [code, input, safe, fallbacks]
    per sample); names: the monitored inputs by index; driver_element: the plan element the
    valve driver played (`ValveDriver`'s plan_element). Times in s, errors in m."""
    codes = fault[:, 0].astype(int)
    seen = sorted(set(codes) - {OK})
    kinds = []
    for code in seen:
        inputs = sorted({names[int(i)] for i in fault[codes == code, 1] if i >= 0})
        kinds.append(CODE_NAMES[code] + (f"({','.join(inputs)})" if inputs else ""))
    safe = fault[:, 2] > 0
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    invalid = np.isin(codes, INVALID)
    faulty = invalid | safe
    driver_centred = None
    if driver_command is not None:
        driver_centred = _after(t, (driver_command == 0.0) & (np.abs(command) > 1e-6))
    driver_plan = _after(t, driver_element > 0) if driver_element is not None else None
    end = float(t[np.nonzero(faulty)[0][-1]]) if np.any(faulty) else None
    resume_s = None
    if end is not None and not faulty[-1]:
        outside = (t > end) & (np.abs(world_error) > RESUMED_BAND_M)
        resume_s = float(t[np.nonzero(outside)[0][-1]] - end) if np.any(outside) else 0.0
    return {
        "fault_kinds": " ".join(kinds) if kinds else "none",
        "fault_first_s": _after(t, codes != OK),
        "fault_safe_s": float(np.sum(safe) * period),
        "fault_safe_first_s": _after(t, safe),
        "fault_recovered": bool(not faulty[-1]) if np.any(faulty) else None,
        "fault_resume_s": resume_s,
        "fault_driver_centred_s": driver_centred,
        "fault_driver_plan_s": driver_plan,
        "fault_below_design_max_m": float(max(0.0, -np.min(world_error))),
        "fault_outcome": fault_outcome(float(np.sum(safe) * period), bool(safe[-1]),
                                       driver_centred, bool(np.any(invalid)), bool(seen),
                                       driver_plan),
    }
