"""The two processes on udpm:// when one of them dies mid-run: the machine's valve driver takes
the valve to centre when the controller is killed, and the controller reports the lost machine
and exits with its own status when the machine is killed. Each runs both processes for real
(a few seconds of real time each, plus their start-up): marked slow."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import dozer_drake
from dozer_drake.apps.controller_process import LOST_PEER_STATUS
from dozer_drake.loading import load_scenario

REPO = Path(dozer_drake.__file__).parents[1]
SCENARIO, DURATION_S = "plant_stationary", 3.0
"""The test law: cheap to run, and its reference keeps the spool moving."""

pytestmark = pytest.mark.slow


def _url(offset: int) -> str:
    return f"udpm://239.255.76.67:{7500 + (os.getpid() + offset) % 200}?ttl=0"


def _start(kind: str, out: Path, url: str, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "dozer_drake.apps.cli", kind, SCENARIO, "--set",
         f"duration_s={DURATION_S}", "--out", str(out), "--lcm-url", url, *extra],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_line(process: subprocess.Popen, pattern: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    for line in process.stdout:
        if pattern in line:
            return
        assert time.monotonic() < deadline, f"no {pattern!r} in time"
    raise AssertionError(f"{process.args[3]} ended before {pattern!r}: {process.stderr.read()}")


KILL_AT_S = 1.0
"""When a `faults:` entry kills a process (simulated time)."""


def _kill_one_mid_run(out: Path, url: str, victim: str,
                      how: str = "signal") -> tuple[subprocess.Popen, ...]:
    """Starts the controller and the machine, kills `victim` ("controller" or "machine") 1 s
    after the machine's clock has started, and returns both once the other one ended. how:
    "signal" (SIGKILL from here) or "faults" (a `ProcessKill` entry given to both processes:
    the victim kills itself at KILL_AT_S of simulated time)."""
    extra = ([f"--set=faults=[!ProcessKill {{process: {victim}, at_s: {KILL_AT_S}}}]"]
             if how == "faults" else [])
    processes = {"controller": _start("controller", out, url, "--quiet", *extra),
                 "machine": _start("machine", out, url, *extra)}
    survivor = processes["machine" if victim == "controller" else "controller"]
    try:
        _wait_for_line(processes["machine"], "running")
        if how == "signal":
            time.sleep(1.0)  # commands flowing
            assert processes[victim].poll() is None
            processes[victim].send_signal(signal.SIGKILL)
        processes[victim].wait(60)
        assert processes[victim].returncode == -signal.SIGKILL
        survivor.wait(180)
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
    return processes["controller"], processes["machine"]


@pytest.mark.parametrize("how", ["signal", "faults"])
def test_when_the_controller_dies_the_driver_centres_the_spool_and_the_blade_holds(tmp_path,
                                                                                    how):
    out = tmp_path / "out"
    _, machine = _kill_one_mid_run(out, _url(0 if how == "signal" else 2), "controller", how)
    assert machine.returncode == 0, machine.stderr.read()
    bus = json.loads((out / "bus_machine.json").read_text())
    series = np.load(out / "timeseries.npz")
    t, spool, edge_z = series["time"], series["spool"][:, 0], series["edge_position"][:, 1]
    last_sent = bus["last_command_sent_s"]
    assert 0.0 < last_sent < DURATION_S - 1.0  # killed mid-run
    scenario = load_scenario(SCENARIO)
    valve, driver = scenario.plant.valve, scenario.valve_driver
    xi, wn = valve.damping_ratio, valve.natural_frequency_rad_s
    # The watchdog time, the ramp, and the spool's 1 % settling time (test_valve_driver).
    response = math.log(100 / math.sqrt(1 - xi * xi)) / (xi * wn)
    centred_by = (last_sent + driver.watchdog_periods * scenario.nmpc.timing.sample_time_s
                  + driver.ramp_s + response)
    after = t >= centred_by
    assert np.all(np.abs(spool[after]) < 0.01)
    assert np.ptp(edge_z[after]) < 0.005


@pytest.mark.parametrize("how", ["signal", "faults"])
def test_when_the_machine_dies_the_controller_reports_it_within_two_sample_times(tmp_path, how):
    out = tmp_path / "out"
    controller, _ = _kill_one_mid_run(out, _url(1 if how == "signal" else 3), "machine", how)
    stderr = controller.stderr.read()
    assert controller.returncode == LOST_PEER_STATUS, stderr
    found = re.search(r"lost the machine: no message from the machine for (\d+) ms", stderr)
    assert found, stderr
    two_ts_ms = 2e3 * load_scenario(SCENARIO).nmpc.timing.sample_time_s
    # Noticed when the timeout ran out, give or take the process's own scheduling.
    assert two_ts_ms <= int(found.group(1)) <= two_ts_ms + 20
    report = json.loads((out / "bus_controller.json").read_text())
    assert report["status"].startswith("lost the machine") and report["steps"] > 0
