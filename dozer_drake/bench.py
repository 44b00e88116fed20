"""Closed-loop benchmark of the NMPC's solvers on the shipped scenarios.

    python -m dozer_drake.bench [--scenarios stationary trench] [--configs CONFIG ...]
                                [--repeats N] [--json FILE] [--profile FILE]
    python -m dozer_drake.bench --scaling [--scaling-configs CONFIG ...]
                                [--scaling-figure FILE] [--json FILE]

Each configuration runs the whole closed-loop scenario (`loading.load_scenario` and
`simulation.simulate`) with the NMPC solving through it (every one through NmpcController and
`ocp.solve_ocp`: the same warm starts, joint-range logic and fallback):

  drake-snopt        SNOPT through MathematicalProgram, numba prediction model (the default)
  drake-ipopt        IPOPT (limited-memory Hessian) through MathematicalProgram, numba model
  drake-rti          the real-time iteration: Gauss-Newton QPs (OSQP) through
                     MathematicalProgram (dozer_drake.control.rti_backend), numba model;
                     its preparation phase (after each command) linearises at the predicted
                     state, its feedback phase (the solve time) is one QP with no rollout
  drake-sqp-gn       the same QPs without a preparation phase: up to 5 line-searched
                     Gauss-Newton iterations at the measured state, all before the command
  drake-snopt-numpy  SNOPT with the numpy prediction model (the reference backend; slow)
  casadi-ipopt       the identical OCP in CasADi, IPOPT with the exact Hessian on the fully
                     expanded SX graph (control.casadi_backend; the `casadi` extra)
  casadi-ipopt-mx    the same on an MX graph calling the one SX step function (mapaccum)
  casadi-sqp-gn      Gauss-Newton SQP with CasADi's qrqp on forward sensitivities (MX over
                     the SX step function, interpreted)
  casadi-sqp-gn-jit  the same, its functions as C compiled by gcc (cached on disk)
  acados-rti         acados SQP real-time iteration, Gauss-Newton, HPIPM, generated C
                     (control.acados_backend; the `acados` extra)
  acados-sqp         acados full SQP (merit line search), otherwise the same

A configuration whose extra is missing is skipped with a line naming the extra. do-mpc is not
among them: it cannot state the OCP (no control horizon shorter than the prediction horizon,
its input-move penalty includes the first move against the last applied input); see the
README.

Per run it reports, from the controller's solve log: the solve wall times (median, p95, p99,
max, in ms, each solve's set-up and preconditioner included: the time from the measurement to
the command), the preparation phase's median and p99 (`prep ms`, drake-rti only: run after the
command, it delays none), the mean solver effort per solve (SolveRecord.cost_evaluations:
prediction-model rollouts for the Drake configurations, the solver's iterations for the
peers), the deadline misses (solves that returned later than nmpc.timing.deadline_ms), the
share of the solve time spent in those rollouts
(`model_time_share`, from SolveRecord.model_ms: the rest is SNOPT or IPOPT, Drake's
MathematicalProgram and the Python callbacks), and the fallbacks (failed solves); from the run:
the simulation wall time and real-time factor (simulated s per wall s, build excluded;
`setup_s` is the diagram build before it, CasADi's graph and derivatives or numba's cache load
included); and the world-frame tracking error of the blade edge (`SimulationResult.world_error_m`: the
plant's edge against scenario.reference at t, or at the edge's world x).
`edge_dz_vs_snopt_max_m` is the largest difference of the edge's world elevation from the
drake-snopt run of the same scenario and repeat. With --repeats N every configuration runs N
times and each statistic is the median of its N per-run values. `deadline_misses` counts the
solves that missed the controller's deadline (0 where none is configured). `tracks_as_well`:
the world error max within TRACKING_TOLERANCE_M of drake-snopt's; the ratio lines compare
drake-snopt with the fastest peer that tracks as well, the fastest such CasADi configuration,
and acados like for like (ACADOS_PAIRS), median and p99, from the same run.

--scaling runs drake-snopt and the given peers on one scenario at Np = 10, 20, 40 (Nc = Np /
2) and at 6, 12, 24 RK4 substeps, and prints the median and p99 solve times as a table and a
log-log figure (`scaling_fields` says how the weights follow the horizon).
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import json
import logging
import math
import os
import platform
import pstats
import sys
import time
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

import numpy as np

from dozer_drake.control import backends

NUMBA = {"nmpc.model.backend": "numba"}
OURS = {
    "drake-snopt": {"solver": "snopt", **NUMBA},
    "drake-ipopt": {"solver": "ipopt", **NUMBA},
    "drake-rti": {"solver": "rti", **NUMBA},
    "drake-sqp-gn": {"solver": "rti", **NUMBA, "nmpc.solver.preparation": False,
                     "nmpc.solver.iterations": 5},
    "drake-snopt-numpy": {"solver": "snopt", "nmpc.model.backend": "numpy"},
}
"""This project's configurations: the solver (a short name, control.backends.SOLVERS) and the
scenario fields each one sets."""
PEERS = {
    # acados states the joint range in every solve: our "always" mode of the same OCP.
    name: {"solver": name, **NUMBA, **({"nmpc.problem.joint_range_constraint": "always"}
                                       if backends.family(name) == "acados" else {})}
    for name in backends.SOLVERS if backends.family(name) in backends.EXTRAS}
"""The peers on the identical OCP (control.casadi_backend, control.acados_backend): every
solver of an optional family."""
CONFIGS = {**OURS, **PEERS}
"""Benchmark configurations: the solver and the scenario fields each one sets."""
ACADOS_PAIRS = (("drake-rti", "acados-rti"), ("drake-snopt", "acados-sqp"),
                ("drake-sqp-gn", "acados-sqp"))
"""Ours against acados, like against like: real-time iteration against RTI, full solves
and Gauss-Newton SQP against full SQP."""

DEFAULT_SCENARIOS = ("stationary", "trench")
DEFAULT_CONFIGS = ("drake-snopt", "drake-ipopt", "drake-rti", "drake-sqp-gn", *PEERS)
BASELINE = "drake-snopt"
SCALING_CONFIGS = ("drake-snopt", "acados-sqp", "casadi-sqp-gn-jit")
"""--scaling's default: ours, and the fastest full-solve peers of the first benchmark."""
TRACKING_TOLERANCE_M = 0.3e-3
"""A configuration tracks as well as drake-snopt if its largest world error is within this of
drake-snopt's in the same scenario and run."""

STAT_KEYS = ("solves", "solve_ms_median", "solve_ms_p95", "solve_ms_p99", "solve_ms_max",
             "iterations_mean", "model_time_share", "rollout_us_median", "failures", "inexact",
             "deadline_misses", "preparation_ms_median", "preparation_ms_p99",
             "preparation_rollouts_mean",
             "setup_s", "wall_s",
             "realtime_factor",
             "world_error_max_m", "world_error_rms_m", "edge_dz_vs_snopt_max_m")


def missing_extra(config: str) -> str | None:
    """The extra a configuration's solver needs and this environment lacks (None: it can run;
    control.backends.missing_extra)."""
    return backends.missing_extra(CONFIGS[config]["solver"])


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine_info() -> dict:
    """What the timings were measured on."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "processor": platform.processor() or platform.machine(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "drake": _version("drake"),
        "casadi": _version("casadi"),
        "acados": _version("comma-deps-acados"),
        "numba": _version("numba"),
        "numpy": _version("numpy"),
    }


def configured_scenario(name: str, config: str, nmpc_fields: dict | None = None):
    """The scenario `name` (shipped name or YAML path) with the configuration's solver
    (`loading.with_solver`: the scenario's own settings of that solver, else its defaults)
    and fields, and `nmpc_fields` on top (paths below nmpc: the scaling study's horizons and
    substeps)."""
    from dozer_drake.loading import load_scenario, with_overrides, with_solver

    scenario = load_scenario(name)
    if scenario.controller != "nmpc":
        raise ValueError(f"scenario {scenario.name!r} uses controller {scenario.controller!r}: "
                         "the benchmark needs an NMPC scenario")
    fields = dict(CONFIGS[config])
    solver = fields.pop("solver")
    fields.update({f"nmpc.{path}": value for path, value in (nmpc_fields or {}).items()})
    return with_overrides(with_solver(scenario, solver), fields)


def run_statistics(result, setup_s: float) -> dict:
    """One run's statistics (see the module docstring)."""
    from dozer_drake.analysis import metrics

    solves = metrics.solve_metrics(result)
    error = result.world_error_m
    wall = result.wall_time_s
    return {
        **{key: solves[key] for key in ("solves", "solve_ms_median", "solve_ms_p95",
                                        "solve_ms_p99", "solve_ms_max",
                                        "model_time_share", "rollout_us_median",
                                        "deadline_misses", "preparation_ms_median",
                                        "preparation_ms_p99", "preparation_rollouts_mean")},
        # The effort per solve: the solver's iterations for a peer, model rollouts for ours.
        "iterations_mean": (solves["solver_iterations_mean"]
                            if solves["rollouts_mean"] is None else solves["rollouts_mean"]),
        "failures": solves["solver_failures"],
        "inexact": solves["solver_inexact"],
        "setup_s": float(setup_s),
        "wall_s": float(wall),
        "realtime_factor": result.scenario.duration_s / wall if wall > 0 else float("inf"),
        "world_error_max_m": float(np.max(np.abs(error))),
        "world_error_rms_m": float(np.sqrt(np.mean(error**2))),
        "edge_dz_vs_snopt_max_m": None,
    }


class _OncePerMessage(logging.Filter):
    """Lets each distinct log message through once and counts the repeats (Drake's IPOPT
    wrapper warns at every iteration-limit hit; the failures column counts those solves)."""

    def __init__(self):
        super().__init__()
        self.seen: set[str] = set()
        self.repeats = 0

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if message in self.seen:
            self.repeats += 1
            return False
        self.seen.add(message)
        return True


@contextlib.contextmanager
def _drake_warnings_once():
    logger = logging.getLogger("drake")
    once = _OncePerMessage()
    logger.addFilter(once)
    try:
        yield once
    finally:
        logger.removeFilter(once)


def run_once(name: str, config: str, nmpc_fields: dict | None = None):
    """Simulates the scenario once in the configuration: (statistics, edge elevation log)."""
    from dozer_drake.simulation import simulate

    scenario = configured_scenario(name, config, nmpc_fields)
    start = time.perf_counter()
    result = simulate(scenario)
    setup_s = time.perf_counter() - start - result.wall_time_s
    return run_statistics(result, setup_s), result.logs["edge_position"][:, 1].copy()


def solver_floor(solves: int = 300, control_horizon: int = 5) -> dict:
    """SNOPT's own cost through MathematicalProgram on the easiest problem of the NMPC's shape:
    Nc variables in the same box as a linear constraint, the same options, and a cost
    callback of the same AutoDiff pattern whose Hessian is the identity (what the
    Gauss-Newton preconditioning aims at) plus a small quartic term, so that SNOPT's
    quasi-Newton method has something to learn. The cost costs about 10 us, so this is the
    floor that Drake + SNOPT put under a solve, whatever the prediction model costs:
    median ms per solve (the best of 5 batches), cost evaluations per solve, and their ratio."""
    from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue
    from pydrake.solvers import MathematicalProgram, SnoptSolver

    from dozer_drake.control.drake_backend import make_solver
    from dozer_drake.nmpc_settings import Snopt, TimingSettings

    target = np.random.default_rng(0).uniform(-0.3, 0.3, control_horizon)
    evaluations = [0]

    def cost(z):
        evaluations[0] += 1
        values, d_z = ExtractValue(z).ravel(), ExtractGradient(z)
        error = values - target
        return AutoDiffXd(0.5 * error @ error + 0.25 * np.sum(values**4),
                          (error + values**3) @ d_z)

    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(control_horizon, "z")
    prog.AddLinearConstraint(np.eye(control_horizon), -np.ones(control_horizon),
                             np.ones(control_horizon), z)
    prog.AddCost(cost, vars=z)
    solver, options = make_solver(Snopt(), TimingSettings())
    batch_medians, counts = [], []
    for _ in range(5):  # a floor: the best of 5 batch medians (the machine's speed drifts)
        times = []
        for _ in range(max(1, solves // 5)):
            evaluations[0] = 0
            start = time.perf_counter()
            result = solver.Solve(prog, np.zeros(control_horizon), options)
            times.append(time.perf_counter() - start)
            counts.append(evaluations[0])
        batch_medians.append(np.median(times))
    if not (isinstance(solver, SnoptSolver) and result.is_success()):
        raise RuntimeError("solver_floor: SNOPT did not solve its quadratic")
    median_ms = 1e3 * float(np.min(batch_medians))
    return {"solve_ms_median": median_ms, "evaluations_mean": float(np.mean(counts)),
            "ms_per_evaluation": median_ms / float(np.median(counts))}


def _label(name: str) -> str:
    """A scenario argument as shown: a YAML path by its file stem, a shipped name as is."""
    path = Path(name)
    return path.stem if path.suffix in (".yaml", ".yml") else name


def _median(values):
    values = [v for v in values if v is not None]
    if not values:
        return None
    return float(np.median(values))


def benchmark(scenarios: Sequence[str], configs: Sequence[str], repeats: int = 1,
              stream=sys.stdout) -> list[dict]:
    """Runs every scenario in every configuration `repeats` times; one row per (scenario,
    config) with the medians of the per-run statistics, the per-run values and the machine."""
    machine = machine_info()
    rows = []
    for name in scenarios:
        runs: dict[str, list[dict]] = {config: [] for config in configs}
        for repeat in range(repeats):
            baseline_z = None
            # The baseline first, so every other run of this repeat can be compared with it.
            for config in sorted(configs, key=lambda c: c != BASELINE):
                with _drake_warnings_once() as once:
                    stats, edge_z = run_once(name, config)
                if config == BASELINE:
                    baseline_z = edge_z
                if baseline_z is not None and baseline_z.shape == edge_z.shape:
                    stats["edge_dz_vs_snopt_max_m"] = float(np.max(np.abs(edge_z - baseline_z)))
                runs[config].append(stats)
                print(f"  {_label(name)} / {config} run {repeat + 1}/{repeats}: "
                      f"median solve {stats['solve_ms_median']:.2f} ms, max "
                      f"{stats['solve_ms_max']:.1f} ms, wall {stats['wall_s']:.1f} s, "
                      f"failures {stats['failures']}, deadline misses "
                      f"{stats['deadline_misses']}", file=stream, flush=True)
                if once.repeats:
                    print(f"    ({once.repeats} repeated Drake log messages not shown)",
                          file=stream, flush=True)
        for config in configs:
            row = {"scenario": _label(name), "config": config, **CONFIGS[config],
                   "repeats": repeats}
            row.update({key: _median([run[key] for run in runs[config]]) for key in STAT_KEYS})
            row["solves"] = int(row["solves"])
            row["failures"] = int(row["failures"])
            row["inexact"] = int(row["inexact"])
            row["deadline_misses"] = int(row["deadline_misses"])
            row["per_run"] = runs[config]
            row["machine"] = machine
            rows.append(row)
    return rows


def _mm(value):
    return "-" if value is None else f"{1e3 * value:.3f}"


def _ms(value):
    return "-" if value is None else f"{value:.2f}"


def _us(value):
    return "-" if value is None else f"{value:.0f}"


def _um(value):
    return "-" if value is None else f"{1e6 * value:.3f}"


def mark_tracking(rows: list[dict], baseline: str = BASELINE) -> None:
    """Sets each row's `tracks_as_well`: its largest world error within TRACKING_TOLERANCE_M
    of the baseline's in the same scenario (None without a baseline row)."""
    for name in dict.fromkeys(r["scenario"] for r in rows):
        scenario_rows = [r for r in rows if r["scenario"] == name]
        ours = next((r for r in scenario_rows if r["config"] == baseline), None)
        for row in scenario_rows:
            row["tracks_as_well"] = None if ours is None else bool(
                row["world_error_max_m"] <= ours["world_error_max_m"] + TRACKING_TOLERANCE_M)


def format_table(rows: list[dict]) -> str:
    """The rows as a fixed-width table (times in ms, errors in mm, edge differences in um)."""
    header = (f"{'scenario':<11} {'config':<18} {'solves':>6} {'med ms':>8} {'p95 ms':>8} "
              f"{'p99 ms':>8} {'max ms':>8} {'miss':>4} {'prep ms':>7} {'it/sol':>7} "
              f"{'model':>5} "
              f"{'us/rol':>6} {'fail':>4} {'inex':>4} {'setup s':>7} "
              f"{'wall s':>7} {'RTF':>6} {'err max mm':>10} {'err rms mm':>10} "
              f"{'dz vs snopt um':>14} {'tracks':>6}")
    lines = [header, "-" * len(header)]
    for r in rows:
        tracks = {True: "yes", False: "no", None: "-"}[r.get("tracks_as_well")]
        lines.append(
            f"{r['scenario']:<11} {r['config']:<18} {r['solves']:>6d} "
            f"{r['solve_ms_median']:>8.2f} {r['solve_ms_p95']:>8.2f} {r['solve_ms_p99']:>8.2f} "
            f"{r['solve_ms_max']:>8.2f} {r['deadline_misses']:>4d} "
            f"{_ms(r.get('preparation_ms_median')):>7} {r['iterations_mean']:>7.1f} "
            f"{100 * r['model_time_share']:>4.0f}% {_us(r['rollout_us_median']):>6} "
            f"{r['failures']:>4d} "
            f"{r['inexact']:>4d} "
            f"{r['setup_s']:>7.2f} {r['wall_s']:>7.2f} {r['realtime_factor']:>6.3f} "
            f"{_mm(r['world_error_max_m']):>10} {_mm(r['world_error_rms_m']):>10} "
            f"{_um(r['edge_dz_vs_snopt_max_m']):>14} {tracks:>6}")
    return "\n".join(lines)


def _ratio(peer: dict, ours: dict, key: str) -> tuple[float, list[float]]:
    """peer[key] / ours[key] from the medians, and repeat by repeat (the two ran back to back,
    so the machine's slow drifts cancel)."""
    paired = [p[key] / o[key] for p, o in zip(peer["per_run"], ours["per_run"], strict=True)]
    return peer[key] / ours[key], paired


def _fastest(rows: list[dict], configs) -> dict | None:
    """The row of `configs` with the lowest median solve time among those that track as
    well as the baseline."""
    candidates = [r for r in rows if r["config"] in configs and r.get("tracks_as_well")]
    return min(candidates, key=lambda r: r["solve_ms_median"], default=None)


def _ratio_line(label: str, peer: dict, ours: dict) -> str:
    median, paired = _ratio(peer, ours, "solve_ms_median")
    p99, _ = _ratio(peer, ours, "solve_ms_p99")
    line = (f"{label}: {peer['config']} / {ours['config']} = {median:.1f} (median), "
            f"{p99:.1f} (p99)")
    if len(paired) > 1:
        line += (f"; median ratio repeat by repeat {', '.join(f'{r:.1f}' for r in paired)}")
    return line


def ratio_lines(rows: list[dict], baseline: str = BASELINE) -> list[str]:
    """Per scenario, from this run: every peer's median and p99 solve time over the
    baseline's (stored in the peer's row), and the lines that count: against the fastest peer
    and the fastest CasADi configuration that track as well as the baseline (over the
    baseline, and over the fastest of our configurations that tracks as well), and against
    acados like for like (ACADOS_PAIRS)."""
    mark_tracking(rows, baseline)
    lines = []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        scenario_rows = [r for r in rows if r["scenario"] == name]
        by_config = {r["config"]: r for r in scenario_rows}
        ours = by_config.get(baseline)
        if ours is None:
            continue
        for row in scenario_rows:
            if row["config"] in PEERS:
                row["solve_ms_median_ratio"], row["solve_ms_median_ratio_per_repeat"] = _ratio(
                    row, ours, "solve_ms_median")
                row["solve_ms_p99_ratio"] = _ratio(row, ours, "solve_ms_p99")[0]
        fastest = _fastest(scenario_rows, PEERS)
        if fastest is not None:
            lines.append(_ratio_line(f"{name}: fastest peer that tracks as well", fastest, ours))
        casadi = _fastest(scenario_rows, [c for c in PEERS if c.startswith("casadi-")])
        if casadi is not None and casadi is not fastest:
            lines.append(_ratio_line(f"{name}: fastest CasADi that tracks as well", casadi,
                                     ours))
        ours_fastest = _fastest(scenario_rows, OURS)
        if ours_fastest is not None and ours_fastest is not ours:
            for peer, label in ((fastest, "fastest peer"), (casadi, "fastest CasADi")):
                if peer is not None and not (label == "fastest CasADi" and peer is fastest):
                    lines.append(_ratio_line(f"{name}: {label} against the fastest of ours, "
                                             "both tracking as well", peer, ours_fastest))
        untracked = [r["config"] for r in scenario_rows
                     if r["config"] in PEERS and r["tracks_as_well"] is False]
        if untracked:
            lines.append(f"{name}: not tracking as well (error max > drake-snopt's + "
                         f"{1e3 * TRACKING_TOLERANCE_M:.1f} mm): {', '.join(untracked)}")
        for ours_config, peer_config in ACADOS_PAIRS:
            if ours_config in by_config and peer_config in by_config:
                lines.append(_ratio_line(f"{name}: like for like", by_config[peer_config],
                                         by_config[ours_config]))
    return lines


def configure_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Declares the benchmark's arguments (shared by `python -m dozer_drake.bench` and a
    `dozer-drake bench` subcommand) and sets `func` to `run`."""
    parser.add_argument("--scenarios", nargs="+", default=list(DEFAULT_SCENARIOS),
                        metavar="SCENARIO", help="shipped NMPC scenarios or YAML files "
                        f"(default: {' '.join(DEFAULT_SCENARIOS)})")
    parser.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS),
                        choices=list(CONFIGS), metavar="CONFIG",
                        help=f"configurations, from {', '.join(CONFIGS)} "
                        f"(default: {' '.join(DEFAULT_CONFIGS)})")
    parser.add_argument("--repeats", type=int, default=1, metavar="N",
                        help="runs per configuration; statistics are medians over them")
    parser.add_argument("--json", metavar="FILE", default=None,
                        help="write the rows (a JSON list, machine info in each) to FILE")
    parser.add_argument("--scaling", action="store_true",
                        help="instead of the table: solve time against Np = 10, 20, 40 "
                        "(Nc = Np / 2) and against 6, 12, 24 RK4 substeps, for "
                        "--scaling-configs, as a table and a log-log figure")
    parser.add_argument("--scaling-configs", nargs="+", default=list(SCALING_CONFIGS),
                        choices=list(CONFIGS), metavar="CONFIG",
                        help=f"configurations of --scaling (default: "
                        f"{' '.join(SCALING_CONFIGS)})")
    parser.add_argument("--scaling-figure", metavar="FILE", default="bench_scaling.png",
                        help="the --scaling figure (default: bench_scaling.png)")
    parser.add_argument("--profile", metavar="FILE", default=None,
                        help="run under cProfile, write its statistics to FILE (pstats format) "
                        "and print the functions with the most time of their own")
    parser.set_defaults(func=run)
    return parser


def add_subcommand(subparsers) -> None:
    """Registers `bench` on a cli subparsers object (see dozer_drake.cli)."""
    configure_parser(subparsers.add_parser(
        "bench", help="benchmark the NMPC's solvers in closed loop",
        description=__doc__.split("\n\n")[0]))


def runnable(configs: Sequence[str], stream=sys.stderr) -> list[str]:
    """The configurations whose extras are installed; the others named, with the extra."""
    configs = list(dict.fromkeys(configs))
    missing = {config: missing_extra(config) for config in configs}
    for extra in dict.fromkeys(e for e in missing.values() if e):
        skipped = [c for c, e in missing.items() if e == extra]
        print(f"bench: the {extra} extra is not installed (pip install "
              f"'dozer_drake[{extra}]'): skipping {', '.join(skipped)}", file=stream)
    return [c for c in configs if missing[c] is None]


def scaling_fields(horizon: int, substeps: int, base) -> dict:
    """The NMPC fields (paths below nmpc) of one point of the scaling study: Np = horizon,
    Nc = Np / 2, the RK4 substeps, and q_growth set so that the error weights span the same
    ratio (q_growth^(Np-2) between k = Np-1 and k = 1) as the scenario's at its own Np
    (`base`: its nmpc_settings.Nmpc): 2^(k-1) over 40 samples would reach 2^38 and make the
    problem numerically meaningless."""
    spread = base.problem.q_growth ** (base.problem.prediction_horizon - 2)
    return {"problem.prediction_horizon": horizon,
            "problem.control_horizon": max(1, horizon // 2), "model.substeps": substeps,
            "problem.q_growth": float(spread ** (1.0 / (horizon - 2)))}


def scaling(scenario: str, configs: Sequence[str], horizons=(10, 20, 40),
            substeps=(6, 12, 24), stream=sys.stdout) -> list[dict]:
    """Solve time against the horizon (Np in `horizons`, Nc = Np / 2, the scenario's
    substeps) and against the RK4 substeps (the scenario's Np and Nc), one closed-loop run
    per configuration and point, without a deadline: rows with the point, median, p99, max and
    the tracking."""
    base = configured_scenario(scenario, configs[0]).nmpc
    points = [("horizon", h, base.model.substeps) for h in horizons]
    points += [("substeps", base.problem.prediction_horizon, n) for n in substeps]
    rows = []
    for study, horizon, steps in points:
        fields = scaling_fields(horizon, steps, base)
        if study == "substeps":
            fields = {"model.substeps": steps}
        # What a solve costs, not where the deadline cut it: at Np = 40 SNOPT's solves reach
        # the default 20 ms deadline, and a capped median says nothing about the growth.
        fields["timing.deadline_ms"] = math.inf
        for config in configs:
            with _drake_warnings_once():
                stats, _ = run_once(scenario, config, fields)
            row = {"scenario": _label(scenario), "config": config, "study": study,
                   "prediction_horizon": fields.get("problem.prediction_horizon",
                                                    base.problem.prediction_horizon),
                   "control_horizon": fields.get("problem.control_horizon",
                                                 base.problem.control_horizon),
                   "substeps": steps, **{key: stats[key] for key in (
                       "solve_ms_median", "solve_ms_p99", "solve_ms_max", "failures",
                       "world_error_max_m", "setup_s", "preparation_ms_median")}}
            rows.append(row)
            print(f"  {study}: {config} Np {row['prediction_horizon']} Nc "
                  f"{row['control_horizon']} substeps {steps}: median "
                  f"{row['solve_ms_median']:.2f} ms, p99 {row['solve_ms_p99']:.2f} ms",
                  file=stream, flush=True)
    return rows


def format_scaling(rows: list[dict]) -> str:
    header = (f"{'study':<9} {'config':<18} {'Np':>3} {'Nc':>3} {'sub':>3} {'med ms':>8} "
              f"{'p99 ms':>8} {'max ms':>8} {'prep ms':>7} {'fail':>4} {'err max mm':>10}")
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(f"{r['study']:<9} {r['config']:<18} {r['prediction_horizon']:>3d} "
                     f"{r['control_horizon']:>3d} {r['substeps']:>3d} "
                     f"{r['solve_ms_median']:>8.2f} {r['solve_ms_p99']:>8.2f} "
                     f"{r['solve_ms_max']:>8.2f} {_ms(r.get('preparation_ms_median')):>7} "
                     f"{r['failures']:>4d} {_mm(r['world_error_max_m']):>10}")
    return "\n".join(lines)


def plot_scaling(rows: list[dict], filename) -> None:
    """Median (solid) and p99 (dashed) solve time against Np and against the substeps, on
    log-log axes, one colour per configuration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    figure, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for axis, (study, key, label) in zip(axes, (
            ("horizon", "prediction_horizon", "prediction horizon Np (Nc = Np / 2)"),
            ("substeps", "substeps", "RK4 substeps per Ts")), strict=True):
        for index, config in enumerate(dict.fromkeys(r["config"] for r in rows)):
            points = sorted((r[key], r["solve_ms_median"], r["solve_ms_p99"]) for r in rows
                            if r["study"] == study and r["config"] == config)
            x, median, p99 = (np.array(v) for v in zip(*points, strict=True))
            colour = f"C{index}"
            axis.loglog(x, median, "o-", color=colour, label=f"{config} median")
            axis.loglog(x, p99, "s--", color=colour, label=f"{config} p99")
            preparation = sorted((r[key], r.get("preparation_ms_median")) for r in rows
                                 if r["study"] == study and r["config"] == config
                                 and r.get("preparation_ms_median") is not None)
            if preparation:  # the real-time iterations' other phase, after the command
                axis.loglog(*zip(*preparation, strict=True), "^:", color=colour,
                            label=f"{config} preparation median")
        axis.set_xlabel(label)
        axis.set_xticks(x, [str(int(v)) for v in x])
        axis.xaxis.set_minor_formatter(NullFormatter())
        axis.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("solve time per NMPC sample (ms)")
    axes[0].legend(fontsize=8)
    figure.suptitle(f"How the solve time grows ({rows[0]['scenario']}, closed loop)")
    figure.tight_layout()
    figure.savefig(filename, dpi=120)
    plt.close(figure)


def run_scaling(args: argparse.Namespace, configs: list[str]) -> int:
    rows = []
    try:
        for name in args.scenarios:
            rows += scaling(name, configs)
    except (ValueError, FileNotFoundError) as error:
        print(f"bench: error: {error}", file=sys.stderr)
        return 2
    print()
    print(format_scaling(rows))
    plot_scaling(rows, args.scaling_figure)
    print(f"figure written to {args.scaling_figure}")
    if args.json:
        Path(args.json).write_text(json.dumps({"scaling": rows, "machine": machine_info()},
                                              indent=2) + "\n")
        print(f"rows written to {args.json}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.repeats < 1:
        print("bench: --repeats must be >= 1", file=sys.stderr)
        return 2
    configs = runnable(args.scaling_configs if args.scaling else args.configs)
    if not configs:
        print("bench: no configuration left to run", file=sys.stderr)
        return 2
    machine = machine_info()
    print("bench: " + ", ".join(f"{k} {v}" for k, v in machine.items()), flush=True)
    if args.scaling:
        return run_scaling(args, configs)
    profiler = cProfile.Profile() if args.profile else None
    try:
        if profiler is not None:
            profiler.enable()
        rows = benchmark(args.scenarios, configs, args.repeats)
    except (ValueError, FileNotFoundError) as error:
        print(f"bench: error: {error}", file=sys.stderr)
        return 2
    finally:
        if profiler is not None:
            profiler.disable()
    if profiler is not None:
        profiler.dump_stats(args.profile)
        print(f"\nprofile written to {args.profile}; functions by own time:")
        pstats.Stats(profiler).sort_stats("tottime").print_stats(12)
    print()
    print(f"median over {args.repeats} run(s) per configuration; miss = deadline misses; "
          "it/sol = rollouts per solve (drake-*) or the solver's iterations per solve (casadi-*, "
          "acados-*); model = share of the solve time in the prediction model's rollouts, "
          "us/rol = one rollout's time (drake-*); tracks = world error max within "
          f"{1e3 * TRACKING_TOLERANCE_M:.1f} mm of drake-snopt's")
    mark_tracking(rows)
    print(format_table(rows))
    for line in ratio_lines(rows):
        print(line)
    if "drake-snopt" in configs:
        floor = solver_floor()
        print("solver floor (Drake + SNOPT on a 5-variable quadratic with a 10 us callback): "
              f"median {floor['solve_ms_median']:.2f} ms per solve, "
              f"{floor['evaluations_mean']:.1f} evaluations, "
              f"{1e3 * floor['ms_per_evaluation']:.0f} us per evaluation")
        for row in rows:
            row["solver_floor"] = floor
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
        print(f"rows written to {args.json}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = configure_parser(argparse.ArgumentParser(
        prog="python -m dozer_drake.bench", description=__doc__.split("\n\n")[0],
        epilog="See the module docstring for what each statistic means."))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
