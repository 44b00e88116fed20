"""`dozer-drake machine SCENARIO`: the simulated machine as its own process on LCM.

It builds the machine process's diagram (`bus.processes.build_machine_process`), sets the
scenario's initial state and publishes the sensors at t = 0; it then waits (publishing them
again every sensor period) for the controller's first command, starts its clock, and runs
paced at real time or at --realtime-rate R (`advance_paced`: behind its target it says so and
reports the rate it reached), publishing the sensors at their rate and feeding the commands it
receives to its valve driver; a heartbeat thread tells the
controller it is alive when its simulation runs slower than real time. At the end it writes the
outputs of `dozer-drake run` (metrics.json, the figures, the time series) and bus.json (the
messages it received and their ages, the rate it reached) and the raw timings of `bus.timing`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from dozer_drake.build.faults import kill_self, kill_time_s
from dozer_drake.build.lookup import find_system
from dozer_drake.build.machine import set_machine_initial_state
from dozer_drake.bus.channels import (
    COMMAND_CHANNEL,
    CONTROLLER_STATUS_CHANNEL,
    DEFAULT_URL,
    HEARTBEAT_CHANNEL,
)
from dozer_drake.bus.codec import from_utime, to_utime
from dozer_drake.bus.dozer_lcm import signal_t, valve_command_t
from dozer_drake.bus.processes import (
    build_machine_process,
    clear_logs,
    collect_logs,
    publishers,
    sample_period_s,
)
from dozer_drake.bus.timing import MACHINE_TIMING, commands_after_latch, realtime_summary
from dozer_drake.errors import UsageError
from dozer_drake.scenario import Scenario
from dozer_drake.simulation import SimulationResult
from dozer_drake.systems.terrain import TerrainBodyMotion


HANDLE_SLICE_MS = 5
"""The longest single wait for LCM messages (ms)."""


class Heartbeat:
    """Publishes `HEARTBEAT_CHANNEL` every period_s of wall time from its own thread while
    running (a context manager), carrying the machine's simulated time. It has an LCM of its
    own on the URL: one shared with the simulation's thread can deadlock (that thread waits in
    HandleSubscriptions holding the LCM, this one in Publish holding Python's lock)."""

    def __init__(self, url: str, clock, period_s: float):
        self._lcm, self._clock, self._period_s = DrakeLcm(url), clock, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="heartbeat", daemon=True)

    def _beat(self) -> None:
        sequence = 0
        while not self._stop.wait(self._period_s):
            sequence += 1
            message = signal_t()
            message.utime, message.sequence = int(time.time() * 1e6), sequence
            message.value, message.size = [float(self._clock())], 1
            self._lcm.Publish(HEARTBEAT_CHANNEL, message.encode())

    def __enter__(self) -> Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


class MachineProcess:
    """The machine process's diagram in a Simulator, stepped by `run_machine` (or by a test,
    beside a `ControllerProcess` on one memq:// LCM)."""

    def __init__(self, scenario: Scenario, lcm: DrakeLcm, realtime_rate: float | None = None):
        self.scenario, self.lcm = scenario, lcm
        self.diagram = build_machine_process(scenario, lcm)
        self.simulator = Simulator(self.diagram)
        ApplySimulatorConfig(scenario.simulator, self.simulator)
        self.realtime_rate = realtime_rate
        """The target rate of `advance_paced` (None: as fast as it goes)."""
        self.context = self.simulator.get_mutable_context()
        self.commands: list[tuple[float, int, float, float]] = []
        """(machine time at arrival (s), sequence, sent time (s), wall time at arrival
        (time.time())) of each command received."""
        self.sample_walls: list[tuple[int, float, float]] = []
        """(utime, wall times (time.time()) at the start and the end of the `advance_to` that
        reached it) per sample: `advance_paced` ends each sample with a 1 us advance that
        publishes it, so its start is when the sample went out, to within that advance."""
        self.pacing = {"paced": False, "slipped_s": 0.0, "late_samples": 0}
        """What `advance_paced` measured of the real-time target (see bus.timing.
        realtime_summary)."""
        self.lcm.Subscribe(COMMAND_CHANNEL, self._on_command)
        self.controller_stepped_s = -math.inf
        """The latest sensor sample the controller reported stepping through."""
        self.lcm.Subscribe(CONTROLLER_STATUS_CHANNEL, self._on_status)
        self._wall_start = None

    def _on_status(self, data: bytes) -> None:
        self.controller_stepped_s = max(self.controller_stepped_s,
                                        from_utime(signal_t.decode(data).utime))

    def handle(self, timeout_s: float) -> None:
        """Handles LCM messages for at most timeout_s, in short calls: a blocked
        HandleSubscriptions holds Python's lock, which the heartbeat thread needs."""
        self.lcm.HandleSubscriptions(max(0, min(HANDLE_SLICE_MS, int(1e3 * timeout_s))))

    def _on_command(self, data: bytes) -> None:
        message = valve_command_t.decode(data)
        self.commands.append((self.context.get_time(), message.sequence,
                              from_utime(message.utime), time.time()))

    def initialize(self) -> None:
        """The scenario's initial state; publishes the sensors at t = 0."""
        machine = find_system(self.diagram, "machine")
        set_machine_initial_state(machine, machine.GetMyMutableContextFromRoot(self.context),
                                  self.scenario)
        self.simulator.Initialize()

    def publish_initial(self) -> None:
        """Publishes the sensors at t = 0 again (while waiting for the controller)."""
        for publisher in publishers(self.diagram):
            publisher.ForcedPublish(publisher.GetMyContextFromRoot(self.context))

    def start(self) -> None:
        """Starts the clock: the received command into the context, the logs from t = 0 (a
        second Initialize, which also restarts the real-time pacing)."""
        clear_logs(self.diagram, self.context)
        self.simulator.Initialize()
        self._wall_start = time.perf_counter()

    def advance_to(self, t: float) -> None:
        """Simulates to t (its publishes included), noting the wall times (`sample_walls`)."""
        start = time.time()
        self.simulator.AdvanceTo(t)
        self.sample_walls.append((to_utime(t), start, time.time()))

    def wait_until(self, perf_time: float) -> None:
        """Handles LCM messages until time.perf_counter() reaches perf_time."""
        while (left := perf_time - time.perf_counter()) > 0:
            if left > 2e-3:
                self.handle(left - 1e-3)
            else:
                time.sleep(left)

    def result(self) -> SimulationResult:
        logs = collect_logs(self.diagram, self.context)
        wall = time.perf_counter() - self._wall_start if self._wall_start else 0.0
        source = find_system(self.diagram, "machine/body_motion")
        final_ground = (source.heights(source.GetMyContextFromRoot(self.context))
                        if isinstance(source, TerrainBodyMotion) else None)
        return SimulationResult(self.scenario, logs, wall,
                                self.simulator.get_integrator().get_num_steps_taken(),
                                final_ground_m=final_ground)

    def bus_report(self) -> dict:
        """The commands received: count, rate, and their age on arrival (machine time minus
        the command's stamp), which includes the controller's own computation."""
        report = {"commands_received": len(self.commands)}
        if self.commands:
            arrivals, sequences, sent, _ = (np.array(column) for column in zip(*self.commands))
            running = arrivals > 0  # the first command arrives before the clock starts
            age_ms = 1e3 * (arrivals - sent)[running]
            wall = time.perf_counter() - self._wall_start if self._wall_start else 0.0
            report |= {
                "command_rate_hz": len(self.commands) / wall if wall > 0 else None,
                "command_age_ms_median": float(np.median(age_ms)) if age_ms.size else None,
                "command_age_ms_p99": (float(np.percentile(age_ms, 99))
                                       if age_ms.size else None),
                "command_age_ms_max": float(np.max(age_ms)) if age_ms.size else None,
                "command_sequence_gaps": int(np.sum(np.diff(sequences) > 1)),
                "commands_after_latch": commands_after_latch(
                    age_ms, self.scenario.delays.valve_dead_time_s),
                "last_command_sent_s": float(sent[-1]),
                "last_command_arrival_s": float(arrivals[-1]),
            }
        if self.pacing["paced"] and len(self.sample_walls) >= 2:
            sim, walls, _ = np.array(self.sample_walls).T
            report["realtime"] = realtime_summary(1e-6 * sim, walls, self.realtime_rate,
                                                  self.pacing["slipped_s"],
                                                  self.pacing["late_samples"])
        return report

    def write_timing(self, out: Path) -> Path:
        """The raw timings (`bus.timing.MACHINE_TIMING`): sample_walls and commands."""
        path = out / MACHINE_TIMING
        np.savez_compressed(path, sample_walls=np.array(self.sample_walls).reshape(-1, 3),
                            commands=np.array(self.commands, dtype=float).reshape(-1, 4))
        return path


def wait_for_command(process: MachineProcess, wait_s: float) -> None:
    """Publishes the t = 0 sensors every sensor period until a first command arrives."""
    period_ms = max(1, int(1e3 * sample_period_s(process.scenario)))
    deadline = time.monotonic() + wait_s
    while not any(command[1] >= 1 for command in process.commands):
        if time.monotonic() > deadline:
            raise TimeoutError(f"no command on {COMMAND_CHANNEL} within {wait_s:g} s: is "
                               f"`dozer-drake controller` running on the same LCM URL?")
        process.publish_initial()
        end = time.monotonic() + 1e-3 * period_ms
        while time.monotonic() < end:
            process.handle(end - time.monotonic())


CONTROLLER_WAIT_S = 10.0
"""How long the machine waits at the end for the controller's files in the same folder."""


def merge_controller_outputs(result: SimulationResult, out: Path, since_wall: float,
                             wait_s: float = CONTROLLER_WAIT_S) -> dict | None:
    """The controller process's logs (controller.npz, written into the same folder after
    since_wall, a time.time()) into result: each series at the machine's log times (the
    controller's sample at or before each, its last one held after it ended), and the NMPC's
    solve log. Returns the controller's report, None if it wrote none within wait_s."""
    from dozer_drake.apps.controller_process import (
        CONTROLLER_LOGS,
        CONTROLLER_REPORT,
        SOLVE_RECORDS,
    )
    from dozer_drake.control.records import SolveLog

    report = out / CONTROLLER_REPORT
    deadline = time.monotonic() + wait_s
    while not (report.exists() and report.stat().st_mtime >= since_wall):
        if time.monotonic() > deadline:
            return None
        time.sleep(0.05)
    t = result.logs["time"]
    with np.load(out / CONTROLLER_LOGS) as data:
        if "time" in data.files:
            rows = np.clip(np.searchsorted(data["time"], t + 1e-9, side="right") - 1, 0, None)
            for name in data.files:
                if name not in ("time", SOLVE_RECORDS):
                    result.logs[name] = data[name][rows]
        if SOLVE_RECORDS in data.files:
            result.solve_log = SolveLog(data[SOLVE_RECORDS])
    return json.loads(report.read_text())


def advance_in_sync(process: MachineProcess, timeout_s: float) -> bool:
    """Advances to scenario.duration_s in lock-step with the controller: after publishing each
    sensor sample t_j it holds its clock until the controller reports (CONTROLLER_STATUS_
    CHANNEL) that it has stepped through t_j, so that every sample and every command is taken
    when the in-process diagram takes it, however fast the two processes get the computer.
    After timeout_s of wall time without that report the controller is taken for gone and the
    machine runs on free (its valve driver's watchdog centres the spool). Returns whether it
    stayed in step to the end."""
    scenario = process.scenario
    period = sample_period_s(scenario)
    j = 0
    while (t_j := j * period) < scenario.duration_s - 1e-9:
        process.advance_to(t_j)
        deadline = time.monotonic() + timeout_s
        while process.controller_stepped_s < t_j - 0.5e-6:
            if time.monotonic() > deadline:
                process.advance_to(scenario.duration_s)
                return False
            process.handle(deadline - time.monotonic())
        j += 1
    process.advance_to(scenario.duration_s)
    return True


LATE_TOLERANCE_S = 1e-3
"""How far (wall time) behind its schedule a sample may be due before the machine counts
itself behind its real-time target."""

PUBLISH_STEP_S = 1e-6
"""`advance_paced` simulates each sample interval to this short of the sample, waits for the
sample's wall time, and then takes this last step, which publishes the sample on time."""


def advance_paced(process: MachineProcess, quiet: bool = False) -> None:
    """Advances to scenario.duration_s at process.realtime_rate, sample by sample: it
    simulates each sensor period as early as it may (to PUBLISH_STEP_S before the sample t_j),
    then waits (handling LCM: the commands) until t_j's wall time on its schedule, and then
    publishes the sample (the last PUBLISH_STEP_S). A sample due before the machine had
    simulated its period means the machine cannot keep its target: it says so on stderr
    (once), counts the sample and the wall time lost (`MachineProcess.pacing`) and moves its
    schedule on by that much. It never catches up: its clock never runs faster than the
    target rate, so that a latency of the controller in wall time is at most rate times that
    much machine time, the time the pilot stage's dead time is counted in."""
    scenario, rate = process.scenario, process.realtime_rate
    period = sample_period_s(scenario)
    process.pacing["paced"] = True
    origin_wall, origin_sim = time.perf_counter(), process.context.get_time()
    steps = int(math.ceil(scenario.duration_s / period - 1e-9))
    for j in range(1, steps + 1):
        t_j = min(j * period, scenario.duration_s)
        process.advance_to(t_j - PUBLISH_STEP_S)
        due = origin_wall + (t_j - origin_sim) / rate
        lag = time.perf_counter() - due
        if lag > LATE_TOLERANCE_S:
            if process.pacing["late_samples"] == 0 and not quiet:
                print(f"machine: behind its {rate:g}x real-time target at t = {t_j:.3f} s (by "
                      f"{1e3 * lag:.0f} ms): it runs on slower than that, without catching "
                      f"up (bus_machine.json: realtime)", file=sys.stderr, flush=True)
            process.pacing["slipped_s"] += lag
            process.pacing["late_samples"] += 1
            origin_wall += lag
        else:
            process.wait_until(due)
        process.advance_to(t_j)


def realtime_line(realtime: dict) -> str:
    """One line on how the machine kept its real-time target."""
    line = (f"machine: real-time rate reached {realtime['rate_reached']:.3g}x (target "
            f"{realtime['target_rate']:g}x, slowest second {realtime['rate_worst_1s']:.3g}x)")
    if realtime["kept_target"]:
        return line
    return (f"{line}: behind the target at {realtime['samples_behind']} samples, "
            f"{realtime['slipped_s']:.2f} s of wall time lost")


def run_machine(scenario: Scenario, url: str = DEFAULT_URL, out_dir: str | Path | None = None,
                wait_s: float = 60.0, quiet: bool = False, sync: bool = False,
                realtime_rate: float = 1.0) -> Path:
    """Runs the machine process to scenario.duration_s and writes its outputs into out_dir
    (default out/<scenario name>); returns the folder. Free-running, `advance_paced` at
    realtime_rate; with sync, `advance_in_sync` (its timeout wait_s)."""
    from dozer_drake.analysis import metrics, plotting
    from dozer_drake.analysis.outputs import write_run_outputs

    out = Path(out_dir) if out_dir is not None else Path("out") / scenario.name
    process = MachineProcess(scenario, DrakeLcm(url), realtime_rate=realtime_rate)
    if sync:  # no faster than real time (Drake's pacing), waiting for the controller
        process.simulator.set_target_realtime_rate(realtime_rate)
    since_wall = time.time()
    process.initialize()
    if not quiet:
        print(f"machine: {scenario.name} on {url}: waiting for the controller", flush=True)
    kill_at = kill_time_s(scenario, "machine")  # a ProcessKill fault
    if kill_at is not None:
        process.simulator.set_monitor(
            lambda context: kill_self() if context.get_time() >= kill_at else None)
    with Heartbeat(url, process.context.get_time, sample_period_s(scenario)):
        wait_for_command(process, wait_s)
        process.start()
        if not quiet:
            print(f"machine: running {scenario.duration_s:g} s at "
                  f"{realtime_rate:g}x real time", flush=True)
        if sync:
            in_sync = advance_in_sync(process, wait_s)
        else:
            advance_paced(process, quiet)
    result = process.result()
    bus = process.bus_report() | {"synchronous": sync}
    if sync:
        bus["stayed_in_sync"] = in_sync
    if scenario.controller == "nmpc":
        controller = merge_controller_outputs(result, out, since_wall)
        bus["controller"] = controller if controller is not None else "no controller report"
    run_metrics = metrics.compute_metrics(result)
    if "realtime" in bus:
        run_metrics["realtime"] = bus["realtime"]
    files = list(write_run_outputs(result, out, run_metrics).values())
    files += plotting.plot_run(result, out)
    (out / "bus_machine.json").write_text(json.dumps(bus, indent=2) + "\n")
    process.write_timing(out)
    if "realtime" in bus:
        print(realtime_line(bus["realtime"]), file=sys.stdout if bus["realtime"]["kept_target"]
              else sys.stderr, flush=True)
    if not quiet:
        print("\n".join(metrics.summary_lines(run_metrics)))
        print(f"machine: outputs in {out}/ (bus: {bus})", flush=True)
    return out


def _run(args: argparse.Namespace) -> int:
    from dozer_drake.apps.process_args import load_process_scenario

    scenario = load_process_scenario(args)
    try:
        run_machine(scenario, args.lcm_url, args.out, args.wait_s, args.quiet, args.sync,
                    args.realtime_rate)
    except TimeoutError as error:
        raise UsageError(error) from error
    return 0


def add_subcommand(subparsers) -> None:
    from dozer_drake.apps.process_args import add_process_arguments

    parser = subparsers.add_parser(
        "machine", help="run the simulated machine as its own process on LCM",
        description="Simulates the machine (body, plant, sensors, valve driver) at real time, "
                    "publishing its sensors on LCM and taking its valve commands from LCM "
                    "(`dozer-drake controller` on the same URL); writes the outputs of "
                    "`dozer-drake run` and bus_machine.json.")
    add_process_arguments(parser)
    parser.add_argument("--sync", action="store_true",
                        help="step in lock-step with the controller: hold the clock after each "
                             "sensor sample until the controller has stepped through it (for a "
                             "computer too busy to run both processes at real time); without "
                             "its report for --wait-s, run on free")
    parser.add_argument("--realtime-rate", type=realtime_rate, default=1.0, metavar="R",
                        help="pace the simulation at R times real time (default 1; 0.5 gives "
                             "a busy computer twice the wall time per sample); behind it, the "
                             "machine says so and reports the rate it reached")
    parser.set_defaults(func=_run)


def realtime_rate(text: str) -> float:
    """--realtime-rate: a rate in (0, 10]."""
    try:
        rate = float(text)
    except ValueError:
        rate = math.nan
    if not 0 < rate <= 10:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: accepted a rate in (0, 10]")
    return rate
