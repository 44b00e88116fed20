"""`dozer-drake run SCENARIO --lcm --compare`: the two-process run against the in-process one.

It simulates the scenario in-process first (so that it does not load the computer during the
real-time run), then runs the two processes (`apps.lcm_run.run_over_lcm`), and prints and
writes into compare.json: the difference of the world error between the two, the machine's
real-time rate, the controller's skipped samples, the message rates and one-way latencies per
channel, and the loop latency from a sensor sample to its command against the pilot stage's
dead time (`bus.timing.bus_summary`), with the computer's load average before and after.

"The same delays": the in-process run and the two processes share the scenario's delays. The
pilot stage takes the command of the sample t_k at t_k + delays.valve_dead_time_s in both, so
the bus's own latency (the sample's way to the controller, its step and solve, the command's
way back) is hidden inside that dead time as long as every command arrives before it: then
both runs take the same commands at the same instants. A command later than that
(`commands_after_latch`) is taken a sample time late, and a skipped sample is a sample the
in-process controller took: both are counted, and either makes the difference honest, not
zero.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dozer_drake.apps.lcm_run import run_over_lcm
from dozer_drake.apps.process_args import load_scenario_and_sets
from dozer_drake.bus.timing import bus_summary


PEER_TIMEOUT_S = 1.0
"""The controller's peer timeout in a comparison (wall time): on a loaded computer a process
can go without the processor for longer than the default 2 Ts, which is no lost machine."""


def world_error_difference(in_process_m: np.ndarray, over_bus_m: np.ndarray) -> dict:
    """max and RMS of the two runs' world-error difference (mm), and each run's max (mm)."""
    if in_process_m.shape != over_bus_m.shape:
        raise ValueError(f"the runs logged {in_process_m.shape} and {over_bus_m.shape} samples")
    difference = over_bus_m - in_process_m
    return {"difference_max_mm": 1e3 * float(np.max(np.abs(difference))),
            "difference_rms_mm": 1e3 * float(np.sqrt(np.mean(difference**2))),
            "in_process_max_mm": 1e3 * float(np.max(np.abs(in_process_m))),
            "over_bus_max_mm": 1e3 * float(np.max(np.abs(over_bus_m)))}


def _ms(summary: dict) -> str:
    if not summary["count"]:
        return "none"
    return (f"median {summary['median_ms']:.2f}, p99 {summary['p99_ms']:.2f}, "
            f"max {summary['max_ms']:.2f} ms")


def report_lines(report: dict) -> list[str]:
    """The comparison as text."""
    world, bus = report["world_error"], report["bus"]
    pacing = "lock-step (--sync)" if report["sync"] else f"{report['realtime_rate']:g}x real time"
    lines = [
        f"{report['scenario']} over {report['url']} at {pacing}; load average "
        f"{report['load_before'][0]:.1f} before, {report['load_after'][0]:.1f} after",
        f"world error: max {world['in_process_max_mm']:.3f} mm in-process, "
        f"{world['over_bus_max_mm']:.3f} mm over LCM; difference max "
        f"{world['difference_max_mm']:.4f} mm, RMS {world['difference_rms_mm']:.4f} mm"]
    realtime = report.get("realtime")
    if realtime:
        lines.append(
            f"machine: rate reached {realtime['rate_reached']:.3g}x (slowest second "
            f"{realtime['rate_worst_1s']:.3g}x), behind its target at "
            f"{realtime['samples_behind']} samples ({realtime['slipped_s']:.2f} s lost)")
    lines += [
        f"controller: {bus['steps']} steps, {bus['samples_skipped']} samples skipped",
        f"loop (sample published -> its command back), wall: {_ms(bus['loop_latency_wall'])}",
        f"command age at the valve driver, machine time: {_ms(bus['command_age_machine'])}; "
        f"dead time {bus['dead_time_ms']:g} ms: {bus['commands_after_latch']} commands after "
        f"the latch",
        "channel: messages, rate (Hz, wall), one-way latency"]
    for channel, numbers in bus["channels"].items():
        rate = "-" if numbers["rate_hz"] is None else f"{numbers['rate_hz']:.1f}"
        lines.append(f"  {channel}: {numbers['messages']}, {rate}, {_ms(numbers['one_way'])}")
    return lines


def compare_over_lcm(scenario_arg: str, sets: Sequence[str], out: str | None, url: str,
                     realtime_rate: float = 1.0, sync: bool = False) -> int:
    """Runs the comparison, prints it and writes compare.json into the run's folder; returns
    the two processes' exit status."""
    from dozer_drake.simulation import simulate

    scenario = load_scenario_and_sets(scenario_arg, sets)
    folder = Path(out) if out is not None else Path("out") / scenario.name
    print(f"dozer-drake: {scenario.name} in-process, then over LCM -> {folder}/", flush=True)
    in_process = simulate(scenario)
    load_before = os.getloadavg()
    status = run_over_lcm(scenario_arg, sets, str(folder), url, quiet=True, sync=sync,
                          realtime_rate=realtime_rate,
                          controller_options=["--peer-timeout-s", str(PEER_TIMEOUT_S)])
    load_after = os.getloadavg()
    if status != 0:
        print(f"dozer-drake: the processes ended with status {status}: no comparison")
        return status
    with np.load(folder / "timeseries.npz") as series:
        over_bus = series["world_error"][:, 0]
    machine = json.loads((folder / "bus_machine.json").read_text())
    report = {"scenario": scenario.name, "url": url, "sync": sync,
              "realtime_rate": realtime_rate, "load_before": list(load_before),
              "load_after": list(load_after),
              "world_error": world_error_difference(in_process.world_error_m, over_bus),
              "realtime": machine.get("realtime"),
              "bus": bus_summary(folder, scenario.delays.valve_dead_time_s)}
    (folder / "compare.json").write_text(json.dumps(report, indent=2) + "\n")
    print("\n".join(report_lines(report)), flush=True)
    return 0
