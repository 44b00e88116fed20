"""The `dozer-drake` console command: every command of the package, one subcommand each.

    dozer-drake run SCENARIO_OR_FILE [--out DIR] [--solver NAME] [--set PATH=VALUE ...]
                    [--meshcat] [--realtime] [--wait [SECONDS]] [--quiet] [--lcm [--lcm-url URL] [--sync]
                    [--realtime-rate R] [--compare]]
    dozer-drake machine SCENARIO_OR_FILE [--out DIR] [--set ...] [--lcm-url URL] [--sync]
                        [--realtime-rate R]
    dozer-drake controller SCENARIO_OR_FILE [--out DIR] [--set ...] [--lcm-url URL]
                           [--replay LCMLOG]
    dozer-drake render SCENARIO_OR_FILE [--out DIR] [--depth N] [--with-loggers]
    dozer-drake sweep STUDY_OR_FILE [--out DIR] [--scheduler ADDRESS] [--workers N]
                      [--samples N] [--seed S] [--quiet]
    dozer-drake compare [--scenarios SCENARIO ...] [--out DIR]
    dozer-drake bench [--scenarios SCENARIO ...] [--configs CONFIG ...] [--repeats N] ...
    dozer-drake sweep-bench [STUDY_OR_FILE] [--workers N ...] [--overhead] [--table-rows N] ...
    dozer-drake --version

`run` and `render` are declared here; each other subcommand by the `add_subcommand` of its
module in dozer_drake.apps (`bench` and `sweep-bench` are also `python -m
dozer_drake.apps.bench` and `python -m dozer_drake.apps.sweep_bench`). Scenarios and studies
are loaded by `dozer_drake.loading` (a shipped name or a YAML path).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from importlib import metadata

from dozer_drake import __version__
from dozer_drake.analysis.outputs import run_to_folder
from dozer_drake.apps import compare, controller_process, machine_process, sweep, sweep_bench
from dozer_drake.apps.bench import main as bench
from dozer_drake.apps.process_args import add_scenario_and_out
from dozer_drake.control.backends import SOLVERS, solver_name
from dozer_drake.errors import ConfigurationError, UsageError
from dozer_drake.loading import load_scenario
from dozer_drake.overrides import parse_assignment

_SUBCOMMANDS = (bench, compare, sweep, sweep_bench, machine_process, controller_process)
"""The modules whose `add_subcommand` declares a subcommand."""


def _run(args: argparse.Namespace) -> int:
    if args.lcm:
        from dozer_drake.apps.lcm_run import run_over_lcm
        from dozer_drake.bus.channels import DEFAULT_URL

        url = args.lcm_url or DEFAULT_URL
        if args.compare:
            from dozer_drake.apps.lcm_compare import compare_over_lcm

            return compare_over_lcm(args.scenario, args.set, args.out, url, args.realtime_rate,
                                    args.sync)
        return run_over_lcm(args.scenario, args.set, args.out, url, args.quiet, args.sync,
                            args.realtime_rate)
    try:
        overrides = dict(parse_assignment(text) for text in args.set)
        scenario = load_scenario(args.scenario, overrides=overrides, solver=args.solver)
    except (ValueError, FileNotFoundError) as error:
        raise UsageError(error) from error
    out = args.out or f"out/{scenario.name}"
    controller = (f"NMPC, {solver_name(scenario.nmpc.solver)}" if scenario.controller == "nmpc"
                  else "PD test law")
    print(f"dozer-drake: {scenario.name} ({controller}), {scenario.duration_s:g} s -> {out}/",
          flush=True)
    meshcat = None
    if args.meshcat or args.realtime or args.wait is not None:
        from dozer_drake.analysis.visualization import start_meshcat

        meshcat = start_meshcat()
        print(f"Meshcat: open {meshcat.web_url()} in a browser to watch", flush=True)
    folder = run_to_folder(scenario, out, progress=not args.quiet, meshcat=meshcat,
                           realtime_rate=1.0 if args.realtime else None)
    print(folder.report())
    if args.wait is not None:
        _wait(args.wait, meshcat.web_url())
    return 0


def _wait(seconds: float, url: str) -> None:
    """Keeps Meshcat's server (and so the browser's view) up: for `seconds`, or until Enter
    when seconds < 0."""
    if seconds >= 0:
        print(f"Meshcat stays at {url} for {seconds:g} s", flush=True)
        time.sleep(seconds)
        return
    try:
        input(f"Meshcat stays at {url}: press Enter to quit ")
    except EOFError:  # no terminal: nothing to wait for
        pass


def _add_run(subparsers) -> None:
    parser = subparsers.add_parser(
        "run", help="simulate one scenario and write its metrics, figures and logs",
        description="Simulates one scenario and writes metrics.json, the figures, the logged "
                    "time series, solves.csv (NMPC), the scenario as run (scenario.yaml) and, "
                    "with --meshcat, meshcat.html into the output folder.")
    add_scenario_and_out(parser)
    parser.add_argument("--solver", choices=SOLVERS, default=None,
                        help="the NMPC's solver by its short name, with that solver's defaults "
                             "unless the scenario already uses it (NMPC scenarios only); --set "
                             "nmpc.solver.FIELD=VALUE then sets its fields")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        help="override any scenario field by its dotted path, validated like "
                             "the file (repeatable), e.g. --set nmpc.problem.q_weight=20 --set "
                             "body_motion.speed_m_s=1.5")
    parser.add_argument("--meshcat", action="store_true",
                        help="show the run in Meshcat (its URL is printed) and record it into "
                             "DIR/meshcat.html")
    parser.add_argument("--realtime", action="store_true",
                        help="run no faster than real time, to watch it live in Meshcat "
                             "(implies --meshcat)")
    parser.add_argument("--wait", nargs="?", type=float, const=-1.0, default=None,
                        metavar="SECONDS",
                        help="keep Meshcat up at the end until Enter is pressed, or for SECONDS "
                             "(implies --meshcat)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines while running")
    parser.add_argument("--lcm", action="store_true",
                        help="run the machine and the controller as two processes talking LCM "
                             "(`dozer-drake machine` and `dozer-drake controller`); the machine "
                             "writes the outputs")
    parser.add_argument("--lcm-url", default=None, metavar="URL",
                        help="the LCM URL with --lcm (default udpm://239.255.76.67:7667?ttl=0)")
    parser.add_argument("--sync", action="store_true",
                        help="with --lcm: the machine in lock-step with the controller "
                             "(`dozer-drake machine --sync`), for a busy computer")
    parser.add_argument("--realtime-rate", type=machine_process.realtime_rate, default=1.0,
                        metavar="R",
                        help="with --lcm: the machine paced at R times real time (default 1), "
                             "the controller following its clock")
    parser.add_argument("--compare", action="store_true",
                        help="with --lcm: run the scenario in-process too and print how the "
                             "two-process run differs from it (world error), the message rates, "
                             "the bus's latencies and the samples the controller skipped "
                             "(compare.json)")
    parser.set_defaults(func=_run)


def _render(args: argparse.Namespace) -> int:
    from dozer_drake.analysis.visualization import render_diagram
    from dozer_drake.build.diagram import build_diagram

    try:
        scenario = load_scenario(args.scenario)
    except (ValueError, FileNotFoundError) as error:
        raise UsageError(error) from error
    try:
        files = render_diagram(build_diagram(scenario), args.out or f"out/{scenario.name}",
                               max_depths=tuple(range(1, args.depth + 1)),
                               loggers=args.with_loggers)
    except RuntimeError as error:
        raise UsageError(error) from error
    print("\n".join(f"wrote {path}" for path in files))
    return 0


def _depth(text: str) -> int:
    try:
        depth = int(text)
    except ValueError:
        depth = 0
    if depth < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: accepted an integer >= 1")
    return depth


def _add_render(subparsers) -> None:
    parser = subparsers.add_parser(
        "render", help="render a scenario's system diagram with Graphviz (SVG and PNG)",
        description="Builds the scenario's diagram and writes diagram.svg and diagram.png: "
                    "the machine and the controller with the signals between them "
                    "(Graphviz's `dot` and pydot needed), without the signal loggers unless "
                    "--with-loggers; with --depth N also diagram_depth<n>.svg/png for each "
                    "level n = 2..N, the systems inside them.")
    add_scenario_and_out(parser)
    parser.add_argument("--depth", type=_depth, default=1, metavar="N",
                        help="render the nested diagrams down to depth N (default 1: the "
                             "machine and the controller as two boxes; 2: their systems)")
    parser.add_argument("--with-loggers", action="store_true",
                        help="draw the VectorLogSink of every logged signal too")
    parser.set_defaults(func=_render)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dozer-drake",
        description="NMPC of a hydraulic bulldozer blade as a Drake system diagram.")
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s {__version__} (drake "
                                f"{metadata.version('drake')})")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_run(subparsers)
    _add_render(subparsers)
    for module in _SUBCOMMANDS:
        module.add_subcommand(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (UsageError, ConfigurationError) as error:  # ConfigurationError: found while building
        parser.exit(2, f"{parser.prog} {args.command}: error: {error}\n")
    except KeyboardInterrupt:
        parser.exit(130, f"\n{parser.prog}: interrupted\n")


if __name__ == "__main__":
    sys.exit(main())
