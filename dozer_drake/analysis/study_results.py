"""A Monte Carlo study's results on disk: the results table, its summary and its figures.

The table (``results.parquet`` and ``results.csv``, one row per run: scenario, variant, sample,
its seed and sampled values, its scalar metrics, its error if it failed) is written as the runs
finish: the Parquet file is rewritten whole after every row (atomically, so it is always a
valid file) and the CSV gets the row appended, so an interrupted study keeps every finished
run. On a rerun the Parquet file is the record: the CSV is rewritten from it.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

TIMING_COLUMNS = ("sim_wall_s", "realtime_factor", "model_time_share", "rollout_us_median",
                  "sample_wall_s", "sample_cpu_s", "worker", "deadline_overshoot_max_ms",
                  "delay_ms_median", "delay_ms_max")
"""Columns that depend on the machine and its load (with every `solve_ms_*` column): a study
rerun with the same seed reproduces every other column bit for bit, as long as no solve
reaches the wall-clock deadline (`nmpc.timing.deadline_ms: .inf` makes sure of it; the
`deadline_stops` column says whether any did)."""

SUMMARY_PERCENTILES = {"p50": 50.0, "p95": 95.0, "max": 100.0}
SUMMARY_ERRORS = ("world_error_max_m", "world_error_rms_m")


def timing_column(name: str) -> bool:
    return name in TIMING_COLUMNS or name.startswith("solve_ms_")


class ResultsTable:
    """results.parquet + results.csv in a study's folder, kept in step row by row."""

    def __init__(self, folder: Path, sort_key: Callable[[dict], tuple]):
        self.parquet = folder / "results.parquet"
        self.csv = folder / "results.csv"
        self._sort_key = sort_key
        self._csv_columns: list[str] | None = None
        self.rows: list[dict] = []
        if self.parquet.is_file():
            self.rows = pd.read_parquet(self.parquet).to_dict("records")
            self._write_csv()

    def keys(self) -> set[tuple]:
        """(scenario, variant, sample) of every row."""
        return {(r["scenario"], r["variant"], int(r["sample"])) for r in self.rows}

    def frame(self) -> pd.DataFrame:
        """The rows sorted by `sort_key`, columns in their first appearance's order."""
        rows = sorted(self.rows, key=self._sort_key)
        columns = list(dict.fromkeys(name for row in rows for name in row))
        return pd.DataFrame.from_records(rows, columns=columns)

    def append(self, row: dict) -> None:
        """Adds a finished run's row to both files at once."""
        self.rows.append(row)
        _replace(self.parquet, lambda path: self.frame().to_parquet(path, index=False))
        if self._csv_columns is None or any(name not in self._csv_columns for name in row):
            self._write_csv()
        else:
            with open(self.csv, "a", newline="") as stream:
                pd.DataFrame([row], columns=self._csv_columns).to_csv(stream, header=False,
                                                                      index=False)

    def finish(self) -> None:
        """Rewrites the CSV sorted like the Parquet file."""
        self._write_csv()

    def _write_csv(self) -> None:
        frame = self.frame()
        _replace(self.csv, lambda path: frame.to_csv(path, index=False))
        self._csv_columns = list(frame.columns)


def _replace(path: Path, write: Callable[[Path], None]) -> None:
    """Writes a file through a temporary one, so a reader never sees half of it."""
    temporary = path.with_name(path.name + ".tmp")
    write(temporary)
    os.replace(temporary, path)


def _percentile(values: pd.Series, q: float) -> float | None:
    values = values.dropna().to_numpy(dtype=float)
    return float(np.percentile(values, q)) if values.size else None


def summarize(frame: pd.DataFrame, scenarios: list[str], variants: list[str]) -> list[dict]:
    """One entry per scenario and variant: the run count, the failures, and over the runs
    that finished p50 / p95 / max of the world error's max and RMS, the p95 of the runs'
    longest solves, the solver failures and (once the metric exists) the deadline misses."""
    entries = []
    for scenario in scenarios:
        for variant in variants:
            rows = frame[(frame["scenario"] == scenario) & (frame["variant"] == variant)]
            ok = rows[rows["status"] == "ok"]
            entry = {"scenario": scenario, "variant": variant, "samples": len(rows),
                     "failed": int((rows["status"] != "ok").sum())}
            for metric in SUMMARY_ERRORS:
                for suffix, q in SUMMARY_PERCENTILES.items():
                    entry[f"{metric}_{suffix}"] = (_percentile(ok[metric], q)
                                                   if metric in ok else None)
            entry["solve_ms_max_p95"] = (_percentile(ok["solve_ms_max"], 95.0)
                                         if "solve_ms_max" in ok else None)
            entry["solve_ms_median_p50"] = (_percentile(ok["solve_ms_median"], 50.0)
                                            if "solve_ms_median" in ok else None)
            for count in ("solver_failures", "deadline_misses"):
                if count in ok:
                    entry[count] = int(ok[count].fillna(0).sum())
            entries.append(entry)
    return entries


def _mm(value: float | None) -> str:
    return "-" if value is None or math.isnan(value) else f"{1e3 * value:.2f}"


def _ms(value: float | None) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.1f}"


def markdown_summary(entries: list[dict], title: str) -> str:
    """The summary as a markdown table (errors in mm, solve times in ms)."""
    deadline = any("deadline_misses" in e for e in entries)
    head = ["scenario", "variant", "samples", "failed", "max error p50 / p95 / max (mm)",
            "RMS error p50 / p95 / max (mm)", "longest solve p95 (ms)", "solver failures"]
    head += ["deadline misses"] if deadline else []
    lines = [f"# {title}", "", "| " + " | ".join(head) + " |",
             "|" + "---|" * len(head)]
    for e in entries:
        cells = [e["scenario"], e["variant"], str(e["samples"]), str(e["failed"])]
        for metric in SUMMARY_ERRORS:
            cells.append(" / ".join(_mm(e[f"{metric}_{s}"]) for s in SUMMARY_PERCENTILES))
        cells += [_ms(e["solve_ms_max_p95"]), str(e.get("solver_failures", "-"))]
        cells += [str(e.get("deadline_misses", "-"))] if deadline else []
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_summary(entries: list[dict], folder: Path, title: str) -> list[Path]:
    json_path, md_path = folder / "summary.json", folder / "summary.md"
    json_path.write_text(json.dumps(entries, indent=2) + "\n")
    md_path.write_text(markdown_summary(entries, title))
    return [json_path, md_path]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_ecdf(frame: pd.DataFrame, scenarios: list[str], variants: list[str],
              path: Path) -> Path:
    """The empirical CDF of each run's max |world error|, one curve per variant."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5.5 * len(scenarios), 4),
                             squeeze=False)
    for ax, scenario in zip(axes[0], scenarios, strict=True):
        for variant in variants:
            rows = frame[(frame["scenario"] == scenario) & (frame["variant"] == variant)
                         & (frame["status"] == "ok")]
            values = np.sort(1e3 * rows["world_error_max_m"].to_numpy(dtype=float))
            if values.size:
                fraction = np.arange(1, values.size + 1) / values.size
                ax.step(values, fraction, where="post", label=f"{variant} ({values.size} runs)")
        ax.set_title(f"{scenario}: max |world error| per run")
        ax.set_xlabel("max |world error| (mm)")
        ax.set_ylabel("fraction of runs")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_error_against_parameters(frame: pd.DataFrame, scenarios: list[str],
                                  variants: list[str], parameters: dict[str, str],
                                  path: Path) -> Path | None:
    """Each run's max |world error| against each sampled value (column -> axis label;
    choices of booleans or text on categorical axes), one colour per variant."""
    if not parameters:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(len(scenarios), len(parameters),
                             figsize=(4 * len(parameters), 3.2 * len(scenarios)), squeeze=False)
    for row_axes, scenario in zip(axes, scenarios, strict=True):
        for ax, (parameter, axis_label) in zip(row_axes, parameters.items(), strict=True):
            values = frame[parameter]
            categorical = not pd.api.types.is_float_dtype(values)
            categories = sorted(values.dropna().unique(), key=str) if categorical else []
            for variant in variants:
                rows = frame[(frame["scenario"] == scenario) & (frame["variant"] == variant)
                             & (frame["status"] == "ok")]
                x = rows[parameter]
                if categorical:
                    x = x.map({c: i for i, c in enumerate(categories)})
                ax.plot(x.to_numpy(dtype=float), 1e3 * rows["world_error_max_m"].to_numpy(
                    dtype=float), "o", ms=3, alpha=0.7, label=variant)
            if categorical:
                ax.set_xticks(range(len(categories)), [str(c) for c in categories])
            ax.set_xlabel(axis_label, fontsize=8)
            ax.set_ylabel(f"{scenario}: max error (mm)", fontsize=8)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_worst_runs(frame: pd.DataFrame, scenarios: list[str], variants: list[str],
                    folder: Path, path: Path, count: int = 3) -> Path:
    """The world-error traces of the `count` runs with the largest max |world error|, per
    scenario and variant (read from each run's trace file)."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(scenarios), len(variants),
                             figsize=(5.5 * len(variants), 3.2 * len(scenarios)), squeeze=False)
    for row_axes, scenario in zip(axes, scenarios, strict=True):
        for ax, variant in zip(row_axes, variants, strict=True):
            rows = frame[(frame["scenario"] == scenario) & (frame["variant"] == variant)
                         & (frame["status"] == "ok")]
            for _, run in rows.nlargest(count, "world_error_max_m").iterrows():
                with np.load(folder / run["trace_file"]) as trace:
                    ax.plot(trace["time_s"], 1e3 * trace["world_error_m"],
                            label=f"sample {run['sample']} (max "
                                  f"{1e3 * run['world_error_max_m']:.2f} mm)")
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_title(f"{scenario} / {variant}: worst {count} runs", fontsize=9)
            ax.set_xlabel("t (s)")
            ax.set_ylabel("world error (mm)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
