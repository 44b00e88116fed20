"""Figures of a plant run (PNG, rendered by matplotlib's Agg canvas; no display needed).

Each figure's title names the scenario, and each PNG carries the full scenario YAML (parameters
included) in its "Description" metadata, so a figure found alone still says what made it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from dozer_drake.scenario import dump_scenario
from dozer_drake.simulation import SimulationResult

FIGURE_SIZE_IN = (8.0, 6.0)
DPI = 120


def _figure(rows: int) -> tuple[Figure, list]:
    fig = Figure(figsize=FIGURE_SIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    return fig, list(axes)


def _save(fig: Figure, result: SimulationResult, path: Path, title: str) -> Path:
    fig.suptitle(f"{result.scenario.name}: {title}")
    fig.savefig(path, metadata={"Title": f"{result.scenario.name}: {title}",
                                "Software": "dozer_drake",
                                "Description": dump_scenario(result.scenario)})
    return path


def _body_moves(result: SimulationResult) -> bool:
    pose = result.logs["body_pose"]
    return bool(np.ptp(pose[:, 1:], axis=0).max() > 1e-6 or np.ptp(pose[:, 0]) > 1e-6)


def plot_joint_tracking(result: SimulationResult, path: Path) -> Path:
    """Joint 1 angle against its reference, and the tracking error."""
    logs, t = result.logs, result.logs["time"]
    theta, ref = logs["joint_state"][:, 0], logs["joint_reference"][:, 0]
    fig, (ax, ax_err) = _figure(2)
    ax.plot(t, ref, "k--", lw=1.2, label="reference")
    ax.plot(t, theta, "C0", lw=1.6, label=r"$\theta_1$")
    ax.set_ylabel("joint 1 angle (rad)")
    ax.legend(loc="best")
    ax_err.plot(t, 1e3 * (ref - theta), "C3")
    ax_err.axhline(0.0, color="k", lw=0.6)
    ax_err.set_ylabel("error ref - θ1 (mrad)")
    return _save(fig, result, path, "joint 1 angle vs reference (PD test law)")


def plot_pressures(result: SimulationResult, path: Path) -> Path:
    """Chamber pressures with the supply, return and relief levels."""
    logs, t = result.logs, result.logs["time"]
    cyl = result.scenario.plant.cylinder
    fig, (ax,) = _figure(1)
    ax.plot(t, logs["pressures"][:, 0] / 1e6, "C0", label="$p_a$ (piston side)")
    ax.plot(t, logs["pressures"][:, 1] / 1e6, "C1", label="$p_b$ (rod side)")
    for level, style, label in ((cyl.relief_pressure_pa, ":", "relief"),
                                (cyl.supply_pressure_pa, "--", "supply"),
                                (cyl.return_pressure_pa, "-.", "return")):
        ax.axhline(level / 1e6, color="0.4", ls=style, lw=1.0)
        ax.annotate(label, (t[-1], level / 1e6), xytext=(-4, 3), textcoords="offset points",
                    ha="right", fontsize=8, color="0.3")
    ax.set_ylabel("chamber pressure (MPa, absolute)")
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="center left")
    return _save(fig, result, path, "cylinder chamber pressures")


def plot_edge_elevation(result: SimulationResult, path: Path) -> Path:
    """World elevation of the blade's cutting edge; with a moving body also its z and pitch."""
    logs, t = result.logs, result.logs["time"]
    moving = _body_moves(result)
    fig, axes = _figure(3 if moving else 1)
    axes[0].plot(t, logs["edge_position"][:, 1], "C2", lw=1.6, label="blade edge")
    axes[0].axhline(0.0, color="0.4", lw=0.8, ls="--", label="ground (z = 0)")
    axes[0].set_ylabel("edge world z (m)")
    axes[0].legend(loc="best")
    if moving:
        axes[1].plot(t, logs["body_pose"][:, 1], "C0")
        axes[1].set_ylabel("body z (m)")
        axes[2].plot(t, logs["body_pose"][:, 2], "C1")
        axes[2].set_ylabel("body pitch (rad)\nnose up +")
        speed = result.scenario.body_motion.speed_m_s
        axes[1].set_title(f"prescribed body motion (forward speed {speed:g} m/s)", fontsize=9)
    return _save(fig, result, path, "blade edge world elevation")


def plot_valve(result: SimulationResult, path: Path) -> Path:
    """Valve command and spool position, with the supply paths' deadband shaded."""
    logs, t = result.logs, result.logs["time"]
    deadband = result.scenario.plant.valve.table_pa.deadband()
    fig, (ax,) = _figure(1)
    ax.axhspan(-deadband, deadband, color="0.85", label=f"P→A/P→B deadband ±{deadband:g}")
    ax.plot(t, logs["command"][:, 0], "C0", lw=1.6, label="command u")
    ax.plot(t, logs["spool"][:, 0], "C1", ls="--", label="spool $x_v$")
    ax.set_ylabel("normalised (1)")
    ax.set_ylim(-1.05, 1.05)
    ax.legend(loc="best")
    return _save(fig, result, path, "valve command and spool position")


def plot_plant_run(result: SimulationResult, out_dir: str | Path) -> list[Path]:
    """Writes joint_tracking.png, pressures.png, edge_elevation.png and valve.png into out_dir
    (created if needed) and returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [
        plot_joint_tracking(result, out / "joint_tracking.png"),
        plot_pressures(result, out / "pressures.png"),
        plot_edge_elevation(result, out / "edge_elevation.png"),
        plot_valve(result, out / "valve.png"),
    ]
