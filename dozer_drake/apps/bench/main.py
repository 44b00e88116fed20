"""`python -m dozer_drake.apps.bench` and `dozer-drake bench`: the benchmark's command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from dozer_drake.apps import bench
from dozer_drake.apps.bench.configurations import (
    CONFIGS,
    DEFAULT_CONFIGS,
    DEFAULT_SCENARIOS,
    SCALING_CONFIGS,
    runnable,
)
from dozer_drake.apps.bench.estimator import estimator_rows, format_estimator
from dozer_drake.apps.bench.plots import plot_scaling
from dozer_drake.apps.bench.profiling import machine_info, profiled, solver_floor
from dozer_drake.apps.bench.scaling import scaling
from dozer_drake.apps.bench.statistics import benchmark
from dozer_drake.apps.bench.tables import (
    TRACKING_TOLERANCE_M,
    format_scaling,
    format_table,
    mark_tracking,
    ratio_lines,
)


def configure_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Declares the benchmark's arguments (shared by `python -m dozer_drake.apps.bench` and
    `dozer-drake bench`) and sets `func` to `run`."""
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
    parser.add_argument("--estimator-samples", type=int, default=2000, metavar="N",
                        help="EKF updates timed per sensor suite after the table "
                        "(apps.bench.estimator; 0: none)")
    parser.add_argument("--profile", metavar="FILE", default=None,
                        help="run under cProfile, write its statistics to FILE (pstats format) "
                        "and print the functions with the most time of their own")
    parser.set_defaults(func=run)
    return parser


def add_subcommand(subparsers) -> None:
    """Registers `bench` on the command's subparsers (dozer_drake.apps.cli)."""
    configure_parser(subparsers.add_parser(
        "bench", help="benchmark the NMPC's solvers in closed loop",
        description=bench.__doc__.split("\n\n")[0]))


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
    try:
        with profiled(args.profile):
            rows = benchmark(args.scenarios, configs, args.repeats)
    except (ValueError, FileNotFoundError) as error:
        print(f"bench: error: {error}", file=sys.stderr)
        return 2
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
    if args.estimator_samples > 0:
        estimator = estimator_rows(samples=args.estimator_samples)
        print(format_estimator(estimator))
        for row in rows:
            row["estimator_update"] = estimator
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
        print(f"rows written to {args.json}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = configure_parser(argparse.ArgumentParser(
        prog="python -m dozer_drake.apps.bench", description=bench.__doc__.split("\n\n")[0],
        epilog="See dozer_drake.apps.bench's docstring for what each statistic means."))
    args = parser.parse_args(argv)
    return args.func(args)
