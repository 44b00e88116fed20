"""`dozer-drake run SCENARIO --lcm`: the machine and the controller as two processes on LCM
(`dozer-drake machine` and `dozer-drake controller` on one URL), started and stopped together."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence

STOP_TIMEOUT_S = 10.0
"""How long the controller may take to end after the machine did."""


def process_command(kind: str, scenario: str, options: Sequence[str]) -> list[str]:
    """The command line of one process: `python -m dozer_drake.apps.cli <kind> SCENARIO ...`."""
    return [sys.executable, "-m", "dozer_drake.apps.cli", kind, scenario, *options]


def run_over_lcm(scenario: str, sets: Sequence[str], out: str | None, url: str,
                 quiet: bool = False, sync: bool = False, realtime_rate: float = 1.0,
                 controller_options: Sequence[str] = ()) -> int:
    """Starts the controller, then the machine (in lock-step with sync, else paced at
    realtime_rate; the controller with controller_options too), waits for the
    machine and then for the controller (stopping it after STOP_TIMEOUT_S); the machine's exit
    status, or the controller's if the machine succeeded and the controller did not. Ctrl-C
    stops both."""
    options = [f"--set={text}" for text in sets] + ["--lcm-url", url]
    if out is not None:
        options += ["--out", out]
    if quiet:
        options.append("--quiet")
    controller = subprocess.Popen(process_command("controller", scenario,
                                                  options + list(controller_options)))
    pacing = ["--sync"] if sync else [f"--realtime-rate={realtime_rate!r}"]
    machine = subprocess.Popen(process_command("machine", scenario, options + pacing))
    try:
        machine_status = machine.wait()
        try:
            controller_status = controller.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            controller.terminate()
            controller_status = controller.wait()
    finally:
        for process in (machine, controller):
            if process.poll() is None:
                process.terminate()
                process.wait()
    return machine_status or controller_status
