"""What `dozer-drake machine` and `dozer-drake controller` share: their arguments and the
scenario they load from them (the same one in both processes)."""

from __future__ import annotations

import argparse

from dozer_drake.bus.channels import DEFAULT_URL
from dozer_drake.errors import UsageError
from dozer_drake.loading import load_scenario, shipped_names
from dozer_drake.overrides import parse_assignment
from dozer_drake.scenario import Scenario


def add_scenario_and_out(parser: argparse.ArgumentParser) -> None:
    """The arguments every scenario subcommand takes: the scenario and the output folder."""
    parser.add_argument("scenario", metavar="SCENARIO_OR_FILE",
                        help="a scenario YAML file, or a shipped scenario: "
                             + ", ".join(shipped_names("scenario")))
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="output folder (default: out/<scenario name>)")


def add_process_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_and_out(parser)
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        help="override a scenario field (repeatable), as for `run`; give the "
                             "same ones to both processes")
    parser.add_argument("--lcm-url", default=DEFAULT_URL, metavar="URL",
                        help=f"the LCM URL (default {DEFAULT_URL})")
    parser.add_argument("--wait-s", type=float, default=60.0, metavar="S",
                        help="how long to wait for the other process at the start (default 60)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def load_scenario_and_sets(scenario: str, sets) -> Scenario:
    """The scenario (a shipped name or a file) with its --set PATH=VALUE overrides."""
    try:
        overrides = dict(parse_assignment(text) for text in sets)
        return load_scenario(scenario, overrides=overrides)
    except (ValueError, FileNotFoundError) as error:
        raise UsageError(error) from error


def load_process_scenario(args: argparse.Namespace) -> Scenario:
    return load_scenario_and_sets(args.scenario, args.set)
