"""How a study's throughput scales with the workers: the same study on a LocalCluster of 1 and
of 2 (or the given) workers, in one run, and the runs per minute of each with their ratio.

    python -m dozer_drake.sweep_bench [STUDY_OR_FILE] [--workers 1 2] [--samples N]
                                      [--repeats R] [--out DIR]

Each count gets a new cluster whose workers are warmed up first (the simulation imported and a
0.2 s NMPC run done, so the compiled model is loaded); the time counted is from the first run's
submission to the last run's row (`StudyOutcome.run_wall_s`), into an empty folder each time.
With --repeats the median over the repeats is reported. The 1-minute load average before and
after each measurement is printed with it: other processes on the machine lower the ratio. The runs, their tables and the figures
go to DIR/<workers>w_<repeat>/, the figures of the measurement to DIR/sweep_bench.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
from pathlib import Path

import pandas as pd

from dozer_drake import sweep
from dozer_drake.bench import machine_info
from dozer_drake.loading import load_scenario, load_study


def warm_up() -> float:
    """A short NMPC run on this worker (imports, diagram build, compiled model loaded)."""
    from dozer_drake.simulation import simulate

    return simulate(load_scenario("stationary", overrides={"duration_s": 0.2})).wall_time_s


def measure(study, workers: int, out: Path) -> dict:
    """One run of the study on a new LocalCluster of `workers` workers."""
    if out.exists():
        shutil.rmtree(out)
    load_before = os.getloadavg()[0]
    with sweep.dask_client(workers=workers) as client:
        client.wait_for_workers(workers)
        client.run(warm_up)
        outcome = sweep.run_study(study, out, client=client, progress=False)
    table = pd.read_parquet(out / "results.parquet")
    return {"workers": workers, "runs": outcome.ran, "run_wall_s": outcome.run_wall_s,
            "runs_per_minute": 60 * outcome.ran / outcome.run_wall_s,
            "run_wall_s_median": float(table["sample_wall_s"].median()),
            # The share of a core each run got: below 1, other processes took the rest.
            "run_cpu_share_median": float((table["sample_cpu_s"] / table["sample_wall_s"])
                                          .median()),
            "failed": int((table["status"] != "ok").sum()),
            "load_average_1min": [load_before, os.getloadavg()[0]]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dozer_drake.sweep_bench",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("study", nargs="?", default="demo", metavar="STUDY_OR_FILE")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--samples", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", default="out/sweep_bench")
    args = parser.parse_args(argv)
    study = load_study(args.study, samples=args.samples)
    out = Path(args.out)
    machine = machine_info()
    print("sweep_bench: " + ", ".join(f"{k} {v}" for k, v in machine.items()), flush=True)
    results = {}
    for workers in args.workers:
        repeats = [measure(study, workers, out / f"{workers}w_{r}") for r in range(args.repeats)]
        for r in repeats:
            print(f"  {workers} worker(s): {r['runs']} runs in {r['run_wall_s']:.1f} s = "
                  f"{r['runs_per_minute']:.1f} runs/min (median run {r['run_wall_s_median']:.2f}"
                  f" s wall at {r['run_cpu_share_median']:.0%} of a core, {r['failed']} failed; "
                  f"load average {r['load_average_1min'][0]:.1f}"
                  f" -> {r['load_average_1min'][1]:.1f} on {machine['cpus_usable']} cores)",
                  flush=True)
        results[workers] = {"repeats": repeats, "runs_per_minute_median": statistics.median(
            r["runs_per_minute"] for r in repeats)}
    lines = [f"study {study.name}: {study.samples} samples x {len(study.scenarios)} scenarios x "
             f"{len(study.variant_overrides())} variants"]
    first = args.workers[0]
    for workers, result in results.items():
        ratio = result["runs_per_minute_median"] / results[first]["runs_per_minute_median"]
        result[f"speedup_over_{first}"] = ratio
        lines.append(f"  {workers} worker(s): {result['runs_per_minute_median']:.1f} runs/min "
                     f"(median of {args.repeats}), {ratio:.2f}x the {first}-worker rate")
    print("\n".join(lines))
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_bench.json").write_text(json.dumps(
        {"machine": machine, "study": study.name, "samples": study.samples,
         "results": {str(k): v for k, v in results.items()}}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
