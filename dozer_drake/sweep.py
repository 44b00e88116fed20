"""`dozer-drake sweep`: a Monte Carlo study (dozer_drake.study) run on Dask distributed.

    dozer-drake sweep STUDY_OR_FILE [--out DIR] [--scheduler ADDRESS] [--workers N]
                      [--samples N] [--seed S] [--quiet]

Every sample runs on every scenario and variant of the study; each such run is one Dask task
(`run_sample`: load the scenario with the sample's values, simulate, compute the metrics). By
default the tasks run on a `LocalCluster` of one single-threaded worker process per core;
`--scheduler` joins an existing cluster (e.g. one started by dask-jobqueue on Slurm or PBS).

DIR holds: study.yaml (the study as run) and base/ (each scenario with its variant, before the
sample's values), results.parquet and results.csv (one row per run, written as each finishes,
see dozer_drake.analysis.study_results), runs/ (each run's scenario as run and its world-error
trace), summary.json and summary.md (per scenario and variant), and the figures. A rerun into
the same DIR runs only what is missing; a DIR of another study is refused.

Failures never drop a run: a run that raises (a sampled value the scenario's validation
refuses, a simulation error) is a row with its error type and message, and a run whose worker
died is run again on another worker (up to ALLOWED_FAILURES times, then recorded as failed).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import socket
import time
import uuid
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import yaml

from dozer_drake.analysis import study_results
from dozer_drake.errors import UsageError
from dozer_drake.loading import load_scenario, load_study, shipped_names
from dozer_drake.scenario import Scenario, dump_scenario
from dozer_drake.study import Sample, Study, draw_samples, dump_study, sample_overrides

ALLOWED_FAILURES = 3
"""How often a run may lose its worker before it is recorded as failed (Dask's
distributed.scheduler.allowed-failures, set on the LocalCluster's scheduler; an external
scheduler keeps its own setting)."""

TASK_RETRIES = 2
"""Dask retries of a task that raised outside `run_sample`'s own error handling (e.g. a worker
that cannot unpickle it)."""

WORKER_PACKAGES = ("dozer_drake", "drake", "numba", "numpy")
"""Packages whose versions every worker must share with the client (checked before the
study starts, by importing the simulation and the compiled model on each worker)."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: a sample's values on one scenario with one variant."""

    scenario: str
    """The scenario's name (its label in the table)."""
    variant: str
    sample: Sample
    base_yaml: str
    """The scenario with the study's overrides and the variant's, as YAML."""
    values: dict
    """Dotted path -> value that the sample sets on the base."""

    @property
    def key(self) -> tuple[str, str, int]:
        return self.scenario, self.variant, self.sample.index

    @property
    def file_stem(self) -> str:
        return f"{self.scenario}__{self.variant}__{self.sample.index:05d}"

    def row_head(self) -> dict:
        """The row's columns that are known before the run: who, which values."""
        return {"scenario": self.scenario, "variant": self.variant,
                "sample": self.sample.index, "seed": self.sample.seed, **self.sample.drawn,
                "overrides": json.dumps(self.values)}


def scalar_metrics(metrics: dict) -> dict:
    """The metrics that are one number each (lists, texts and option tables left out)."""
    return {name: value for name, value in metrics.items()
            if value is None or (isinstance(value, (int, float)) and name != "scenario")}


def run_sample(spec: RunSpec) -> dict:
    """Runs one sample on a worker: its row, and for a run that finished its world-error
    trace and its scenario as run. An exception is caught and recorded in the row."""
    from dozer_drake.analysis.metrics import compute_metrics
    from dozer_drake.simulation import simulate

    start, cpu_start = time.perf_counter(), time.process_time()
    row = spec.row_head()
    trace, scenario_yaml = None, None
    try:
        scenario = load_scenario(data=spec.base_yaml, overrides=spec.values)
        scenario_yaml = dump_scenario(scenario)
        result = simulate(scenario)
        row |= {"status": "ok", "error_type": "", "error_message": "",
                **scalar_metrics(compute_metrics(result))}
        trace = {"time_s": result.logs["time"], "world_error_m": result.world_error_m}
    except Exception as error:  # noqa: BLE001 - every failure is recorded, none is fatal
        row |= _failure(error)
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["sample_wall_s"] = time.perf_counter() - start
    row["sample_cpu_s"] = time.process_time() - cpu_start
    return {"row": row, "trace": trace, "scenario_yaml": scenario_yaml}


def _failure(error: BaseException) -> dict:
    return {"status": "failed", "error_type": type(error).__name__,
            "error_message": str(error) or repr(error)}


def worker_environment() -> dict:
    """The versions of WORKER_PACKAGES where this runs, after importing what a run needs."""
    import dozer_drake.model.compiled  # noqa: F401 - numba must load on the worker
    import dozer_drake.simulation  # noqa: F401 - and pydrake

    return {name: metadata.version(name) for name in WORKER_PACKAGES}


def check_workers(client) -> None:
    """Every connected worker imports pydrake and numba and has the client's versions."""
    mine = worker_environment()
    try:
        theirs = client.run(worker_environment)
    except Exception as error:
        raise UsageError(f"a worker cannot import the simulation: {type(error).__name__}: "
                         f"{error}") from error
    for worker, versions in theirs.items():
        different = {k: v for k, v in versions.items() if v != mine[k]}
        if different:
            raise UsageError(f"worker {worker} has {different}, the client {mine}: install "
                             "the same versions on every worker")


def default_workers() -> int:
    """One worker per usable core."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None):
    """A Client of the cluster at `scheduler`, or of a new LocalCluster of `workers`
    single-threaded worker processes (default: one per core), closed on exit."""
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
        cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                               processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    client = Client(cluster)
    try:
        yield client
    finally:
        # Workers first, then the scheduler: a worker whose scheduler is gone logs errors.
        client.close()
        cluster.scale(0)
        cluster.close()


def _file_label(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", name)


def base_scenarios(study: Study) -> dict[tuple[str, str], Scenario]:
    """(scenario label, variant) -> the scenario with the study's overrides and the
    variant's, validated (a bad value stops the study here, before anything runs)."""
    bases = {}
    for entry in study.scenarios:
        for variant, assignments in study.variant_overrides().items():
            try:
                scenario = load_scenario(entry, overrides={**study.overrides, **assignments})
            except (ValueError, FileNotFoundError) as error:
                raise UsageError(f"study {study.name!r}: scenario {entry!r}, variant "
                                 f"{variant!r}: {error}") from error
            label = _file_label(scenario.name)
            if (label, variant) in bases:
                raise UsageError(f"study {study.name!r}: two scenarios are named {label!r}: "
                                 "give them distinct names")
            bases[label, variant] = scenario
    return bases


def run_specs(study: Study, bases: dict[tuple[str, str], Scenario]) -> list[RunSpec]:
    """Every run of the study, scenario by scenario, variant by variant, sample by sample."""
    samples = draw_samples(study)
    return [RunSpec(label, variant, sample, dump_scenario(base),
                    sample_overrides(study, sample, base))
            for (label, variant), base in bases.items() for sample in samples]


def record_study(out: Path, study: Study, bases: dict[tuple[str, str], Scenario]) -> None:
    """Writes study.yaml and base/*.yaml, or, if DIR holds a study already, checks that it
    is this one (the sample count may differ: a larger one extends it)."""
    study_file, base_dir = out / "study.yaml", out / "base"
    texts = {f"{label}__{variant}.yaml": dump_scenario(base)
             for (label, variant), base in bases.items()}
    if study_file.is_file():
        recorded = yaml.safe_load(study_file.read_text())
        current = yaml.safe_load(dump_study(study))
        differ = sorted(k for k in set(recorded) | set(current)
                        if k != "samples" and recorded.get(k) != current.get(k))
        differ += sorted(name for name, text in texts.items()
                         if (base_dir / name).is_file() and (base_dir / name).read_text() != text)
        if differ:
            raise UsageError(f"{out} holds the results of another study (it differs in "
                             f"{', '.join(differ)}): give another --out, or remove {out}")
    out.mkdir(parents=True, exist_ok=True)
    base_dir.mkdir(exist_ok=True)
    study_file.write_text(dump_study(study))
    for name, text in texts.items():
        (base_dir / name).write_text(text)


@dataclass
class StudyOutcome:
    """What `run_study` did."""

    out_dir: Path
    summary: list[dict]
    runs: int
    """Runs in the study (scenarios x variants x samples)."""
    ran: int
    """Runs done by this call (the others were in DIR already)."""
    run_wall_s: float = 0.0
    """Wall time from the first run's submission to the last run's row (s): the cluster's
    start-up, the workers' check and the summary left out."""
    files: list[Path] = field(default_factory=list)

    def report(self) -> str:
        lines = [study_results.markdown_summary(self.summary, "summary").split("\n", 2)[2]]
        rate = f" in {self.run_wall_s:.1f} s ({60 * self.ran / self.run_wall_s:.1f} runs per " \
            "minute)" if self.ran else ""
        lines.append(f"{self.ran} of {self.runs} runs done now{rate}; outputs in "
                     f"{self.out_dir}/:")
        lines += [f"  {path.name}" for path in self.files]
        return "\n".join(lines)


def run_study(study: Study, out_dir: str | Path, scheduler: str | None = None,
              workers: int | None = None, client=None, progress: bool = True,
              on_row=None) -> StudyOutcome:
    """Runs the study's missing runs on Dask (an existing `client`, the cluster at
    `scheduler`, or a new LocalCluster of `workers`), appending each row to DIR's table as it
    finishes; then writes the summary and the figures over the whole table. `on_row(row,
    client)` is called after each row is written."""
    out = Path(out_dir)
    bases = base_scenarios(study)
    record_study(out, study, bases)
    specs = run_specs(study, bases)
    order = {key: i for i, key in enumerate(spec.key for spec in specs)}

    def position(row: dict) -> tuple:
        """The study's order (rows of samples beyond its count last)."""
        key = (row["scenario"], row["variant"], int(row["sample"]))
        return order.get(key, len(order)), key

    table = study_results.ResultsTable(out, sort_key=position)
    done = table.keys()
    todo = [spec for spec in specs if spec.key not in done]
    run_wall_s = 0.0
    if todo:
        runs_dir = out / "runs"
        runs_dir.mkdir(exist_ok=True)
        context = dask_client(scheduler, workers) if client is None else nullcontext(client)
        with context as active:
            check_workers(active)
            start = time.perf_counter()
            _run_on(active, todo, len(specs), table, runs_dir, progress, on_row, study.name)
            run_wall_s = time.perf_counter() - start
    table.finish()
    files = [table.parquet, table.csv] + summarize_study(study, out, table.frame(), bases)
    return StudyOutcome(out, json.loads((out / "summary.json").read_text()), len(specs),
                        len(todo), run_wall_s, files)


def _run_on(client, todo: list[RunSpec], total: int, table, runs_dir: Path, progress: bool,
            on_row, name: str) -> None:
    from dask.distributed import as_completed
    from tqdm import tqdm

    futures = {client.submit(run_sample, spec, key=f"{spec.file_stem}-{uuid.uuid4().hex[:8]}",
                             retries=TASK_RETRIES, pure=False): spec for spec in todo}
    failed = 0
    with tqdm(total=total, initial=total - len(todo), unit="run", desc=name,
              disable=not progress, dynamic_ncols=True) as bar:
        for future in as_completed(futures):
            spec = futures.pop(future)
            if future.status == "finished":
                outcome = future.result()
            else:  # the task itself failed: e.g. its worker died ALLOWED_FAILURES times
                outcome = {"row": spec.row_head() | _failure(_task_error(future)),
                           "trace": None, "scenario_yaml": None}
            future.release()
            row = _store_run(outcome, spec, runs_dir)
            table.append(row)
            failed += row["status"] != "ok"
            bar.set_postfix(failed=failed)
            bar.update()
            if on_row is not None:
                on_row(row, client)


def _task_error(future) -> BaseException:
    try:
        return future.exception()
    except BaseException as error:  # noqa: BLE001 - e.g. CancelledError
        return error


def _store_run(outcome: dict, spec: RunSpec, runs_dir: Path) -> dict:
    """Writes a run's trace and scenario into runs/ and returns its row with their paths."""
    import numpy as np

    row = outcome["row"]
    row["scenario_file"], row["trace_file"] = "", ""
    if outcome["scenario_yaml"] is not None:
        path = runs_dir / f"{spec.file_stem}.yaml"
        path.write_text(outcome["scenario_yaml"])
        row["scenario_file"] = f"runs/{path.name}"
    if outcome["trace"] is not None:
        path = runs_dir / f"{spec.file_stem}.npz"
        np.savez_compressed(path, **outcome["trace"])
        row["trace_file"] = f"runs/{path.name}"
    return row


def summarize_study(study: Study, out: Path, frame, bases) -> list[Path]:
    """summary.json, summary.md and the figures, over the study's current samples."""
    scenarios = list(dict.fromkeys(label for label, _ in bases))
    variants = list(study.variant_overrides())
    frame = frame[frame["sample"] < study.samples]
    title = f"Study {study.name}: {study.samples} samples, seed {study.seed}"
    files = study_results.write_summary(study_results.summarize(frame, scenarios, variants),
                                        out, title)
    if (frame["status"] == "ok").any():
        parameters = {p.label: f"{p.label} (factor)" if p.relative else p.label
                      for p in study.parameters}
        files.append(study_results.plot_ecdf(frame, scenarios, variants,
                                             out / "ecdf_world_error_max.png"))
        figure = study_results.plot_error_against_parameters(
            frame, scenarios, variants, parameters, out / "error_against_parameters.png")
        files += [figure] if figure else []
        files.append(study_results.plot_worst_runs(frame, scenarios, variants, out,
                                                   out / "worst_runs.png"))
    return files


def _run(args: argparse.Namespace) -> int:
    if args.scheduler is not None and args.workers is not None:
        raise UsageError("--workers applies to the LocalCluster only: the cluster at "
                         "--scheduler has its own workers")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: accepted an integer >= 1")
    try:
        study = load_study(args.study, samples=args.samples, seed=args.seed)
    except (ValueError, FileNotFoundError) as error:
        raise UsageError(error) from error
    out = Path(args.out or f"out/{study.name}")
    where = args.scheduler or f"a LocalCluster of {args.workers or default_workers()} workers"
    print(f"dozer-drake sweep: {study.name}, {study.samples} samples x "
          f"{len(study.scenarios)} scenarios x {len(study.variant_overrides())} variants on "
          f"{where} -> {out}/", flush=True)
    try:
        outcome = run_study(study, out, args.scheduler, args.workers, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"\ninterrupted: the finished runs are in {out}/results.parquet; the same "
              "command resumes the study", flush=True)
        raise
    print(outcome.report())
    return 0


def add_subcommand(subparsers) -> None:
    """Registers `sweep` on a cli subparsers object (see dozer_drake.cli)."""
    parser = subparsers.add_parser(
        "sweep", help="run a Monte Carlo study on Dask and summarise it",
        description="Runs every sample of a study on every scenario and variant on Dask "
                    "distributed, appending each run to DIR/results.parquet and "
                    "DIR/results.csv as it finishes (a rerun resumes), then writes "
                    "summary.json, summary.md and the figures.")
    parser.add_argument("study", metavar="STUDY_OR_FILE",
                        help="a study YAML file, or a shipped study: "
                             + ", ".join(shipped_names("study")))
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="output folder (default: out/<study name>)")
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help="join the Dask cluster of this scheduler (e.g. "
                             "tcp://host:8786) instead of starting a LocalCluster")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="LocalCluster worker processes (default: one per core)")
    parser.add_argument("--samples", type=int, default=None, metavar="N",
                        help="override the study's sample count (a larger one extends a "
                             "finished study)")
    parser.add_argument("--seed", type=int, default=None, metavar="S",
                        help="override the study's seed")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=_run)
