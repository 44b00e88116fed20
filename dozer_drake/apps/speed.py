"""The closed loop's speed and the plant's accuracy, this tree against another (today's main).

    python -m dozer_drake.apps.speed [--baseline /work/wt/baseline] [--repeats 3]
    python -m dozer_drake.apps.speed --accuracy [--scenarios trench stationary ...]
    python -m dozer_drake.apps.speed --calls [--scenarios trench] [--solver rti]

Speed: the trench scenario with SNOPT and with the RTI, each run in a fresh process pinned to
one core, this tree and the baseline tree interleaved (new, old, new, old, ...), so that both
see the same machine load. Per configuration the medians of: the simulation's wall time
(`AdvanceTo`), its realtime factor, the solves' own time (the sum of solves.csv's wall_ms: the
floor of a run), the RTI's preparation phases (the sum of preparation_ms: the solver's work
after each command is out, in the same update), the plant's time (the machine subdiagram
alone, simulated over the same 10 s with the run's logged valve command replayed: same
integrator, same events), the rest (wall - solves - preparation - plant: the controller's
other systems, loggers and the framework), the
plant's share of the run, and the new/old ratios; and the CPU times of the run's AdvanceTo and
of the plant alone (process time: on a shared machine less disturbed by other jobs than wall
time, which a waiting process also accrues); the plant replay's derivative evaluations, the
CPU time of one evaluation of the machine (`_evaluation_cost`) and, for this tree, of its C++
part alone (the floor that Python systems cannot go below: MultibodyPlant, body drives,
InverseDynamics).

Accuracy: per shipped scenario, the valve command of a closed-loop run (this tree) replayed
into the machine alone, simulated by this tree at the scenario's own integrator settings
and by the baseline tree at a tight reference setting (runge_kutta5, accuracy 1e-9 by
default); the largest difference of the blade edge's world position over the logged samples.
Then the closed-loop world error (max and RMS) of each tree at its own settings.

Each measurement runs `worker` in a subprocess with PYTHONPATH set to the tree under test, so
only APIs that both trees have are used here (dozer_drake.loading, simulation, build.machine).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

THIS_TREE = Path(__file__).resolve().parents[2]
DEFAULT_BASELINE = Path("/work/wt/baseline")
SPEED_CONFIGS = (("trench", "snopt"), ("trench", "rti"))


# --- the worker (runs inside the tree under test) ----------------------------------------------


def _load(name: str, solver: str | None, simulator: dict | None, no_deadline: bool = False):
    from dozer_drake.loading import load_scenario, with_overrides

    overrides = {f"simulator.{key}": value for key, value in (simulator or {}).items()}
    scenario = load_scenario(name, solver=solver, overrides=overrides or None)
    if no_deadline and scenario.controller == "nmpc":
        scenario = with_overrides(scenario, {"nmpc.timing.deadline_ms": "inf"})
    return scenario


def _count_cpu_time() -> list[float]:
    """The process's CPU time spent inside Simulator.AdvanceTo, accumulated in the list's one
    entry: less sensitive than wall time to other jobs on a shared machine."""
    import time

    from pydrake.systems.analysis import Simulator

    spent, advance = [0.0], Simulator.AdvanceTo

    def timed(self, t):
        start = time.process_time()
        try:
            return advance(self, t)
        finally:
            spent[0] += time.process_time() - start

    Simulator.AdvanceTo = timed
    return spent


def _closed_loop(name: str, solver: str | None, out: Path, no_deadline: bool = False) -> dict:
    """A closed-loop run (`simulation.simulate`); no_deadline: the NMPC's deadline off, so that
    the result does not depend on the machine's load."""
    import numpy as np

    from dozer_drake.simulation import simulate

    scenario = _load(name, solver, None, no_deadline)
    cpu = _count_cpu_time()
    result = simulate(scenario)
    np.savez(out, time=result.logs["time"], command=result.logs["command"][:, 0],
             edge=result.logs["edge_position"])
    error = np.abs(result.world_error_m)
    solves_s = (float(np.sum(result.solve_log.array("wall_ms"))) / 1e3
                if result.solve_log is not None else 0.0)
    try:  # the RTI's preparation phases (a tree without the field: none)
        preparation_s = float(np.sum(result.solve_log.array("preparation_ms"))) / 1e3
    except (AttributeError, ValueError):
        preparation_s = 0.0
    return {"wall_s": result.wall_time_s, "cpu_s": cpu[0], "solves_s": solves_s,
            "preparation_s": preparation_s,
            "steps": result.integrator_steps, "duration_s": scenario.duration_s,
            "max_world_error_m": float(error.max()),
            "rms_world_error_m": float(np.sqrt(np.mean(error**2)))}


def _machine_replay(name: str, commands: Path, out: Path | None, simulator: dict | None) -> dict:
    """The machine alone, its valve_command the logged command of a closed-loop run: the
    value logged at t_i is the one held on (t_(i-1), t_i), sampled by a zero-order hold at the
    log period so that the command changes at the same event times as in the closed loop."""
    import time

    import numpy as np
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput

    from dozer_drake.build.machine import (build_machine, connect_command_replay,
                                           set_machine_initial_state)

    scenario = _load(name, None, simulator)
    log = np.load(commands)
    times, command = log["time"], log["command"]
    period = float(times[1] - times[0])
    builder = DiagramBuilder()
    machine = builder.AddNamedSystem("machine", build_machine(scenario))
    hold = connect_command_replay(builder, machine, times[:-1], command[1:])
    logger = LogVectorOutput(machine.GetOutputPort("true_edge_position"), builder, period)
    diagram = builder.Build()
    simulator_ = Simulator(diagram)
    ApplySimulatorConfig(scenario.simulator, simulator_)
    context = simulator_.get_mutable_context()
    set_machine_initial_state(machine, machine.GetMyMutableContextFromRoot(context), scenario)
    hold.SetVectorState(hold.GetMyMutableContextFromRoot(context), command[1:2])
    simulator_.Initialize()
    start, cpu = time.perf_counter(), time.process_time()
    simulator_.AdvanceTo(scenario.duration_s)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    data = logger.FindLog(context)
    if out is not None:
        np.savez(out, time=data.sample_times(), edge=data.data().T)
    integrator = simulator_.get_integrator()
    return {"wall_s": wall, "cpu_s": cpu, "steps": integrator.get_num_steps_taken(),
            "evaluations": integrator.get_num_derivative_evaluations()}


def _per_evaluation_us(diagram, context, evaluations: int = 3000) -> float:
    """CPU time (us) of one CalcTimeDerivatives of `diagram` near `context`'s state: before
    each, the time moves by 1 us and the continuous state by 1e-9 per element, so that every
    cache entry is computed again, as in an integrator's stage (setting them included). The
    best of three batches: the least disturbed by other jobs."""
    import time

    derivatives = diagram.AllocateTimeDerivatives()
    t0, best = context.get_time(), float("inf")
    x0 = context.get_continuous_state_vector().CopyToVector()
    states = [x0 + 1e-9 * (i % 2) for i in range(2)]
    for _ in range(3):
        start = time.process_time()
        for i in range(evaluations):
            context.SetTime(t0 + 1e-6 * (i + 1))
            context.SetContinuousState(states[i % 2])
            diagram.CalcTimeDerivatives(context, derivatives)
        best = min(best, (time.process_time() - start) / evaluations * 1e6)
    return best


def _evaluation_cost(name: str, floor: bool) -> dict:
    """The CPU time of one derivative evaluation of the machine (its command inputs held
    constant, at its initial state at t = 1 s) and, with floor, of its C++ part alone: the
    MultibodyPlant with its body drives (`body_drive`, InverseDynamics' gravity compensation),
    the body-motion source and a constant arm torque in place of the hydraulics, i.e. what the
    machine would cost with every Python system free."""
    import numpy as np
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from dozer_drake.build.machine import build_machine, set_machine_initial_state

    scenario = _load(name, None, None)
    builder = DiagramBuilder()
    machine = builder.AddNamedSystem("machine", build_machine(scenario))
    try:
        from dozer_drake.systems.command_stamp import command_message
    except ImportError:  # a tree from before the plan-carrying message: command and stamp
        message = {"valve_command": [0.1], "command_stamp": [1.0, 0.5],
                   "command_reference": [np.nan, 0.0]}
    else:
        message = command_message([0.1] * machine.GetInputPort("command_plan").size(), 1, 0.5)
    for port, value in message.items():
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), machine.GetInputPort(port))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    set_machine_initial_state(machine, machine.GetMyMutableContextFromRoot(context), scenario)
    context.SetTime(1.0)
    result = {"machine_us": _per_evaluation_us(diagram, context)}
    if floor:
        result["cpp_floor_us"] = _cpp_floor_us(scenario)
    return result


def _cpp_floor_us(scenario) -> float:
    """`_evaluation_cost`'s C++ part alone (this tree's APIs: build.machine, systems.plant)."""
    import numpy as np
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from dozer_drake.build.machine import body_motion_source
    from dozer_drake.systems.plant import (add_dozer_plant, body_drive, named_state,
                                           set_arm_mass_properties)

    builder = DiagramBuilder()
    plant, _ = add_dozer_plant(builder, body_drives=True)
    arm_context = plant.CreateDefaultContext()
    set_arm_mass_properties(plant, arm_context, scenario.plant.arm)
    motion = builder.AddSystem(body_motion_source(scenario))
    drive = builder.AddSystem(body_drive(plant, arm_context))
    torque = builder.AddSystem(ConstantVectorSource(np.zeros(plant.num_velocities())))
    builder.Connect(motion.GetOutputPort("state"), drive.GetInputPort("desired_state"))
    builder.Connect(plant.get_state_output_port(), drive.GetInputPort("plant_state"))
    builder.Connect(drive.GetOutputPort("actuation"), plant.get_actuation_input_port())
    builder.Connect(torque.get_output_port(), plant.get_applied_generalized_force_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    set_arm_mass_properties(plant, plant_context, scenario.plant.arm)
    plant.SetPositionsAndVelocities(plant_context, named_state(plant, [0.0, 0.0, 0.0, 0.05],
                                                               [1.0, 0.0, 0.0, 0.0]))
    context.SetTime(1.0)
    return _per_evaluation_us(diagram, context)


def calls(name: str, solver: str | None, most: int = 30) -> None:
    """How often each calc of the project's systems runs in a closed-loop run of this tree
    (deadline off), next to the run's derivative evaluations: what runs on every evaluation
    (about one call per evaluation or more), at the samples or at the log samples. Counted by
    cProfile, whose per-call times are inflated by the profiler (read the counts)."""
    import cProfile
    import pstats

    from pydrake.systems.analysis import Simulator

    from dozer_drake.simulation import simulate

    evaluations, advance = [0], Simulator.AdvanceTo

    def counted(self, t):
        try:
            return advance(self, t)
        finally:
            evaluations[0] = self.get_integrator().get_num_derivative_evaluations()

    Simulator.AdvanceTo = counted
    scenario = _load(name, solver, None, no_deadline=True)
    profile = cProfile.Profile()
    profile.runcall(simulate, scenario)
    systems = f"{os.sep}dozer_drake{os.sep}systems{os.sep}"
    rows = [(primitive, cumulative, f"{Path(file).name}:{line}({function})")
            for (file, line, function), (primitive, _, _, cumulative, _)
            in pstats.Stats(profile).stats.items() if systems in file]
    print(f"{name} ({solver or 'its own solver'}): {evaluations[0]} derivative evaluations")
    print(f"{'calls':>9}{'per eval':>10}{'us (prof.)':>12}  function")
    for primitive, cumulative, label in sorted(rows, reverse=True)[:most]:
        print(f"{primitive:>9}{primitive / max(evaluations[0], 1):>10.2f}"
              f"{cumulative / primitive * 1e6:>12.1f}  {label}")


def worker(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="speed --worker")
    parser.add_argument("job", choices=("closed_loop", "replay", "evaluation"))
    parser.add_argument("--floor", action="store_true", help="evaluation: the C++ floor too")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--solver")
    parser.add_argument("--commands", type=Path)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--simulator", type=json.loads, default=None)
    parser.add_argument("--core", type=int)
    parser.add_argument("--no-deadline", action="store_true")
    args = parser.parse_args(argv)
    if args.core is not None:
        os.sched_setaffinity(0, {args.core})
    if args.job == "closed_loop":
        result = _closed_loop(args.scenario, args.solver, args.out, args.no_deadline)
    elif args.job == "evaluation":
        result = _evaluation_cost(args.scenario, args.floor)
    else:
        result = _machine_replay(args.scenario, args.commands, args.out, args.simulator)
    print("RESULT " + json.dumps(result))


# --- the driver ----------------------------------------------------------------------------------


def _run(tree: Path, *args: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    completed = subprocess.run([sys.executable, __file__, "--worker", *args], env=env,
                               capture_output=True, text=True, check=False)
    lines = [line for line in completed.stdout.splitlines() if line.startswith("RESULT ")]
    if completed.returncode != 0 or not lines:
        raise RuntimeError(f"worker {args} in {tree} failed:\n{completed.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def _speed_once(tree: Path, name: str, solver: str, core: int, folder: Path) -> dict:
    commands = folder / f"{tree.name}_{name}_{solver}.npz"
    run = _run(tree, "closed_loop", "--scenario", name, "--solver", solver, "--out",
               str(commands), "--core", str(core))
    plant = _run(tree, "replay", "--scenario", name, "--commands", str(commands), "--core",
                 str(core))
    run["plant_s"], run["plant_cpu_s"] = plant["wall_s"], plant["cpu_s"]
    run["evaluations"] = plant.get("evaluations", float("nan"))
    # The rest: neither the solver (its solves and, for the RTI, the preparation phases that
    # follow them in the same updates) nor the plant.
    run.setdefault("preparation_s", 0.0)
    run["rest_s"] = run["wall_s"] - run["solves_s"] - run["preparation_s"] - run["plant_s"]
    run["realtime_factor"] = run["duration_s"] / run["wall_s"]
    run["plant_share"] = run["plant_s"] / run["wall_s"]
    run["plant_cpu_share"] = run["plant_cpu_s"] / run["cpu_s"]
    print(f"  {tree.name} {name} {solver}: " + json.dumps(run), flush=True)
    return run


COLUMNS = (("wall_s", "wall s", "{:.2f}"), ("realtime_factor", "RTF", "{:.1f}"),
           ("solves_s", "solves s", "{:.3f}"), ("preparation_s", "prep s", "{:.3f}"),
           ("plant_s", "plant s", "{:.2f}"),
           ("rest_s", "rest s", "{:.2f}"), ("plant_share", "plant share", "{:.2f}"),
           ("cpu_s", "cpu s", "{:.2f}"), ("plant_cpu_s", "plant cpu s", "{:.2f}"),
           ("plant_cpu_share", "cpu share", "{:.2f}"),
           ("steps", "steps", "{:.0f}"), ("evaluations", "evals", "{:.0f}"),
           ("machine_us", "us / eval", "{:.1f}"), ("max_world_error_m", "max err mm", "{:.4f}"))


def speed(baseline: Path, repeats: int, core: int) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, solver in SPEED_CONFIGS:
            runs = {"new": [], "old": []}
            for _ in range(repeats):
                for label, tree in (("new", THIS_TREE), ("old", baseline)):
                    runs[label].append(_speed_once(tree, name, solver, core, Path(tmp)))
            for label, tree in (("new", THIS_TREE), ("old", baseline)):
                cost = _run(tree, "evaluation", "--scenario", name, "--core", str(core),
                            *(["--floor"] if label == "new" else []))
                row = {"config": f"{name} {solver}", "tree": label, **cost}
                for key, *_ in COLUMNS:
                    if key not in cost:
                        row[key] = statistics.median(run[key] for run in runs[label])
                rows.append(row)
    return rows


def print_speed(rows: list[dict]) -> None:
    header = f"{'config':<14}{'tree':<6}" + "".join(f"{title:>12}" for _, title, _ in COLUMNS)
    print(header)
    for row in rows:
        scale = {"max_world_error_m": 1e3}
        print(f"{row['config']:<14}{row['tree']:<6}" + "".join(
            f"{fmt.format(row[key] * scale.get(key, 1.0)):>12}" for key, _, fmt in COLUMNS))
    print()
    for row in rows:
        if "cpp_floor_us" in row:
            print(f"{row['config']} ({row['tree']}): C++ floor {row['cpp_floor_us']:.1f} us per "
                  f"evaluation (MultibodyPlant + body drives + InverseDynamics, no Python "
                  f"system), {row['cpp_floor_us'] * row['evaluations'] / 1e6:.2f} s CPU at "
                  f"the run's {row['evaluations']:.0f} evaluations; the machine "
                  f"{row['machine_us']:.1f} us")
    print("\nnew/old ratios (medians, same run):")
    for config in dict.fromkeys(row["config"] for row in rows):
        new, old = (next(r for r in rows if r["config"] == config and r["tree"] == t)
                    for t in ("new", "old"))
        print(f"  {config}: wall {new['wall_s'] / old['wall_s']:.3f} "
              f"(speed-up {old['wall_s'] / new['wall_s']:.2f}x), plant "
              f"{new['plant_s'] / old['plant_s']:.3f} (speed-up "
              f"{old['plant_s'] / new['plant_s']:.2f}x), run CPU {new['cpu_s'] / old['cpu_s']:.3f}, "
              f"plant CPU {new['plant_cpu_s'] / old['plant_cpu_s']:.3f}, wall / solves "
              f"{new['wall_s'] / new['solves_s']:.2f} (old {old['wall_s'] / old['solves_s']:.2f})")


def accuracy(baseline: Path, names: list[str], reference: dict, core: int) -> list[dict]:
    import numpy as np

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name in names:
            commands, old_commands = folder / f"{name}.npz", folder / f"{name}_old.npz"
            new_loop = _run(THIS_TREE, "closed_loop", "--scenario", name, "--out",
                            str(commands), "--core", str(core), "--no-deadline")
            old_loop = _run(baseline, "closed_loop", "--scenario", name, "--out",
                            str(old_commands), "--core", str(core), "--no-deadline")
            new_edge, ref_edge = folder / f"{name}_new_edge.npz", folder / f"{name}_ref.npz"
            new = _run(THIS_TREE, "replay", "--scenario", name, "--commands", str(commands),
                       "--out", str(new_edge), "--core", str(core))
            ref = _run(baseline, "replay", "--scenario", name, "--commands", str(commands),
                       "--out", str(ref_edge), "--simulator", json.dumps(reference), "--core",
                       str(core))
            a, b = np.load(new_edge), np.load(ref_edge)
            n = min(len(a["time"]), len(b["time"]))
            assert np.allclose(a["time"][:n], b["time"][:n])
            rows.append({
                "scenario": name,
                "edge_diff_m": float(np.max(np.abs(a["edge"][:n] - b["edge"][:n]))),
                "steps": new["steps"], "reference_steps": ref["steps"],
                "max_err_new_mm": new_loop["max_world_error_m"] * 1e3,
                "max_err_old_mm": old_loop["max_world_error_m"] * 1e3,
                "rms_err_new_mm": new_loop["rms_world_error_m"] * 1e3,
                "rms_err_old_mm": old_loop["rms_world_error_m"] * 1e3})
            print(rows[-1], flush=True)
    return rows


def print_accuracy(rows: list[dict], reference: dict) -> None:
    print(f"\nPlant accuracy: edge of this tree at the scenario's settings against the baseline "
          f"at {reference} (command replayed), and closed-loop world errors")
    print(f"{'scenario':<18}{'edge diff m':>14}{'steps':>8}{'ref steps':>10}"
          f"{'max new mm':>12}{'max old mm':>12}{'d max mm':>10}{'rms new':>10}{'rms old':>10}"
          f"{'d rms mm':>10}")
    for r in rows:
        print(f"{r['scenario']:<18}{r['edge_diff_m']:>14.2e}{r['steps']:>8}"
              f"{r['reference_steps']:>10}{r['max_err_new_mm']:>12.4f}{r['max_err_old_mm']:>12.4f}"
              f"{r['max_err_new_mm'] - r['max_err_old_mm']:>10.4f}{r['rms_err_new_mm']:>10.4f}"
              f"{r['rms_err_old_mm']:>10.4f}{r['rms_err_new_mm'] - r['rms_err_old_mm']:>10.4f}")


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--worker"]:
        worker(argv[1:])
        return
    parser = argparse.ArgumentParser(prog="python -m dozer_drake.apps.speed",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", type=Path, default=DEFAULT_BASELINE,
                        help="the tree to compare against (today's main)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--core", type=int, default=0, help="the core every run is pinned to")
    parser.add_argument("--accuracy", action="store_true",
                        help="the plant-accuracy table instead of the speed table")
    parser.add_argument("--calls", action="store_true",
                        help="this tree's calc calls per closed-loop run (cProfile) instead")
    parser.add_argument("--solver", help="--calls: the solver (default: the scenario's)")
    parser.add_argument("--scenarios", nargs="*")
    parser.add_argument("--reference", type=json.loads,
                        default={"integration_scheme": "runge_kutta5", "accuracy": 1e-9},
                        help="the baseline's simulator settings for the reference (JSON)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    if args.calls:
        sys.path.insert(0, str(THIS_TREE))
        for name in args.scenarios or ["trench"]:
            calls(name, args.solver)
        return
    if args.accuracy:
        sys.path.insert(0, str(THIS_TREE))
        from dozer_drake.loading import shipped_names

        names = args.scenarios or shipped_names("scenario")
        print_accuracy(accuracy(args.baseline, names, args.reference, args.core),
                       args.reference)
        return
    print_speed(speed(args.baseline, args.repeats, args.core))


if __name__ == "__main__":
    main()
