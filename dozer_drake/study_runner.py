"""Running a Monte Carlo study (dozer_drake.study) on Dask distributed: `run_study`, the
library half of `dozer-drake sweep` (dozer_drake.apps.sweep is its command line).

Every sample runs on every scenario and variant of the study; each such run is one Dask task
(`run_sample`: the scenario with the sample's values, simulated, its metrics). By default the
tasks run on a `LocalCluster` of one single-threaded worker process per core; a scheduler's
address joins an existing cluster (e.g. one started by dask-jobqueue on Slurm or PBS).

A task carries only the sample's values: each worker holds the study's base scenarios (each
scenario with its variant), given to it once by a Dask WorkerPlugin (`study_plugin`, also on a
worker that joins or restarts later), parsed once, and warmed up by one short run per variant
(pydrake and the compiled model loaded), so that a run's time is its simulation and solves.

DIR holds: study.yaml (the study as run) and base/ (each scenario with its variant, before the
sample's values), results.csv and results.parquet (one row per run: the CSV appended as each
run finishes, the Parquet file written once when the study ends or is interrupted, the rows
kept in results.pending.jsonl until then; see dozer_drake.analysis.study_results), runs/ (each
run's scenario as run and its world-error trace), summary.json and summary.md (per scenario
and variant), and the figures. A rerun into the same DIR runs only what is missing; a DIR of
another study is refused.

Failures never drop a run: a run that raises (a sampled value the scenario's validation
refuses, a simulation error) is a row with its error type and message, and a run whose worker
died is run again on another worker (up to ALLOWED_FAILURES times, then recorded as failed).
"""

from __future__ import annotations

import functools
import hashlib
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
from dozer_drake.loading import load_scenario, with_overrides
from dozer_drake.scenario import Scenario, dump_scenario
from dozer_drake.study import Sample, Study, draw_samples, dump_study, sample_overrides

logger = logging.getLogger(__name__)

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

SCHEDULER_TIMEOUT_S = 5.0
"""How long a client waits for the scheduler at a given address to answer (s): long enough
for a busy one on a network, short enough that a wrong address is said at once (Dask's own
default is 30 s)."""

WARM_UP_DURATION_S = 0.05
"""The simulated time of a worker's warm-up run per variant (a solve or two)."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: a sample's values on one scenario with one variant."""

    scenario: str
    """The scenario's name (its label in the table)."""
    variant: str
    sample: Sample
    base: str
    """Its base scenario (the scenario with the study's overrides and the variant's) by the
    digest of its YAML (`base_digest`), as the workers hold it."""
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


TEXT_METRICS = ("fault_outcome", "fault_kinds")
"""Texts kept in the results table: what a run's faults did, named (`analysis.faults`)."""


def scalar_metrics(metrics: dict) -> dict:
    """The metrics that are one number each (lists, option tables and texts left out, but
    `TEXT_METRICS`)."""
    return {name: value for name, value in metrics.items()
            if value is None or name in TEXT_METRICS
            or (isinstance(value, (int, float)) and name != "scenario")}


_BASE_TEXTS: dict[str, str] = {}
"""Where runs execute (a worker): base digest -> the base scenario's YAML (`hold_bases`)."""


def base_digest(text: str) -> str:
    """The name of a base scenario: the digest of its YAML."""
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def hold_bases(texts: dict[str, str]) -> None:
    """Gives this process the base scenarios (digest -> YAML) that runs refer to."""
    _BASE_TEXTS.update(texts)


@functools.lru_cache(maxsize=256)
def _base_scenario(base: str) -> Scenario:
    """A base scenario parsed once per process (`with_overrides` copies it for each run)."""
    if base not in _BASE_TEXTS:
        raise RuntimeError(f"this worker has no base scenario {base}: the study's worker "
                           "plugin (study_runner.study_plugin) is not registered on its cluster")
    return load_scenario(data=_BASE_TEXTS[base])


def run_sample(spec: RunSpec) -> dict:
    """Runs one sample on a worker: its row, and for a run that finished its world-error
    trace and its scenario as run. An exception is caught and recorded in the row."""
    from dozer_drake.analysis.metrics import compute_metrics
    from dozer_drake.simulation import simulate

    start, cpu_start = time.perf_counter(), time.process_time()
    row = spec.row_head()
    trace, scenario_yaml = None, None
    base = _base_scenario(spec.base)  # outside the try: a worker without bases is no run's error
    try:
        scenario = with_overrides(base, spec.values)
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


def warm_up(texts: dict[str, str], bases: list[str]) -> None:
    """Holds the base scenarios (digest -> YAML) and runs each of `bases` briefly
    (WARM_UP_DURATION_S), so that a worker's first run of the study does not load what every
    run needs (the compiled model's kernels from numba's cache, the controller's first-use
    set-up). A failed warm-up run is logged: the study's own runs record their errors. A
    base this process holds already has had its warm-up (the plugin registered again, e.g.
    by a resumed study on the same cluster)."""
    cold = [base for base in bases if base not in _BASE_TEXTS]
    hold_bases(texts)
    for base in cold:
        spec = RunSpec("warm-up", "", Sample(-1, 0, {}), base,
                       {"duration_s": WARM_UP_DURATION_S})
        row = run_sample(spec)["row"]
        if row["status"] != "ok":
            logger.warning("the warm-up run of base scenario %s failed: %s: %s", base,
                           row["error_type"], row["error_message"])


def study_plugin(texts: dict[str, str], bases: list[str]):
    """A Dask WorkerPlugin that calls `warm_up(texts, bases)` on every worker of the cluster,
    those there now and those that join or restart later (the scheduler keeps it), before the
    worker runs a task. Named by the bases, so that registering it again replaces it."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class StudyBases(WorkerPlugin):
        # Defined here, not at the module's top, so that importing this module does not import
        # distributed; Dask pickles the class by value.
        def __init__(self, texts: dict[str, str], bases: list[str]):
            self.texts, self.bases = texts, bases
            self.name = "dozer_drake.study_runner-" + base_digest("".join(sorted(texts)))

        def setup(self, worker):
            warm_up(self.texts, self.bases)

    return StudyBases(texts, bases)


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
def dask_client(scheduler: str | None = None, workers: int | None = None, *,
                scheduler_timeout_s: float = SCHEDULER_TIMEOUT_S):
    """A Client of the cluster at `scheduler` (a UsageError if none answers there within
    `scheduler_timeout_s`), or of a new LocalCluster of `workers` single-threaded worker
    processes (default: one per core), closed on exit."""
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=scheduler_timeout_s)
        except (OSError, ValueError) as error:  # ValueError: not an address Dask can use
            raise UsageError(f"no Dask scheduler answers at {scheduler} within "
                             f"{scheduler_timeout_s:g} s: {error}") from error
        with client:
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
    variant's, validated (a bad value stops the study here, before anything runs), for each
    variant that runs on the scenario (`Study.runs_variant`)."""
    bases = {}
    for entry in study.scenarios:
        common = _load_base(study, entry, "", {}) if study.variant_requires else None
        variants = {variant: assignments
                    for variant, assignments in study.variant_overrides().items()
                    if common is None or study.runs_variant(variant, common)}
        if not variants:
            raise UsageError(f"study {study.name!r}: scenario {entry!r} runs none of the "
                             f"variants (variant_requires: {study.variant_requires})")
        for variant, assignments in variants.items():
            scenario = _load_base(study, entry, variant, assignments)
            label = _file_label(scenario.name)
            if (label, variant) in bases:
                raise UsageError(f"study {study.name!r}: two scenarios are named {label!r}: "
                                 "give them distinct names")
            bases[label, variant] = scenario
    return bases


def _load_base(study: Study, entry: str, variant: str, assignments: dict) -> Scenario:
    """The scenario `entry` with the study's overrides and then a variant's."""
    try:
        return load_scenario(entry, overrides={**study.overrides, **assignments})
    except (ValueError, FileNotFoundError) as error:
        which = f", variant {variant!r}" if variant else ""
        raise UsageError(f"study {study.name!r}: scenario {entry!r}{which}: {error}") from error


def base_texts(bases: dict[tuple[str, str], Scenario]) -> dict[tuple[str, str], str]:
    """(scenario label, variant) -> the base scenario's YAML."""
    return {key: dump_scenario(base) for key, base in bases.items()}


def run_specs(study: Study, bases: dict[tuple[str, str], Scenario],
              texts: dict[tuple[str, str], str] | None = None) -> list[RunSpec]:
    """Every run of the study, scenario by scenario, variant by variant, sample by sample
    (`texts`: the bases' YAML, `base_texts`)."""
    texts = base_texts(bases) if texts is None else texts
    samples = draw_samples(study)
    return [RunSpec(label, variant, sample, base_digest(texts[label, variant]),
                    sample_overrides(study, sample, base))
            for (label, variant), base in bases.items() for sample in samples]


def record_study(out: Path, study: Study, bases: dict[tuple[str, str], Scenario]) -> None:
    """Writes study.yaml and base/*.yaml, or, if DIR holds a study already, checks that it
    is this one (the sample count may differ: a larger one extends it)."""
    study_file, base_dir = out / "study.yaml", out / "base"
    texts = {f"{label}__{variant}.yaml": dump_scenario(base)
             for (label, variant), base in bases.items()}
    blocking = next((p for p in (out, *out.parents) if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise UsageError(f"{out} cannot be the study's folder: {blocking} is a file (give "
                         "another --out)")
    if study_file.is_file():
        # A field the recorded study lacks (written before the field existed) has its default.
        recorded = yaml.safe_load(dump_study(Study())) | yaml.safe_load(study_file.read_text())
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


def run_study(study: Study, out_dir: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, client=None, progress: bool = True,
              on_row=None, scheduler_timeout_s: float = SCHEDULER_TIMEOUT_S) -> StudyOutcome:
    """Runs the study's missing runs on Dask (an existing `client`, the cluster at
    `scheduler`, which must answer within `scheduler_timeout_s`, or a new LocalCluster of
    `workers`), appending each row to DIR's table as it finishes; then writes the summary and
    the figures over the whole table. `on_row(row, client)` is called after each row is
    written."""
    out = Path(out_dir)
    bases = base_scenarios(study)
    record_study(out, study, bases)
    texts = base_texts(bases)
    specs = run_specs(study, bases, texts)
    order = {key: i for i, key in enumerate(spec.key for spec in specs)}

    def position(row: dict) -> tuple:
        """The study's order (rows of samples beyond its count last)."""
        key = (row["scenario"], row["variant"], int(row["sample"]))
        return order.get(key, len(order)), key

    table = study_results.ResultsTable(out, sort_key=position)
    done = table.keys()
    todo = [spec for spec in specs if spec.key not in done]
    run_wall_s = 0.0
    try:
        if todo:
            runs_dir = out / "runs"
            runs_dir.mkdir(exist_ok=True)
            context = (nullcontext(client) if client is not None else dask_client(
                scheduler, workers, scheduler_timeout_s=scheduler_timeout_s))
            with context as active:
                check_workers(active)
                warm = {}  # one warm-up run per variant, of its first scenario
                for (_, variant), text in texts.items():
                    warm.setdefault(variant, base_digest(text))
                active.register_plugin(study_plugin(
                    {base_digest(text): text for text in texts.values()}, list(warm.values())))
                start = time.perf_counter()
                _run_on(active, todo, total=len(specs), table=table, runs_dir=runs_dir,
                        progress=progress, on_row=on_row, name=study.name)
                run_wall_s = time.perf_counter() - start
    finally:
        table.finish()  # also when interrupted: results.parquet holds every finished run
    files = [table.parquet, table.csv] + summarize_study(study, out, table.frame(), bases)
    return StudyOutcome(out_dir=out, summary=json.loads((out / "summary.json").read_text()),
                        runs=len(specs), ran=len(todo), run_wall_s=run_wall_s, files=files)


def _run_on(client, todo: list[RunSpec], *, total: int, table, runs_dir: Path,
            progress: bool, on_row, name: str) -> None:
    from dask.distributed import as_completed
    from tqdm import tqdm

    keys = [f"{spec.file_stem}-{uuid.uuid4().hex[:8]}" for spec in todo]
    futures = dict(zip(client.map(run_sample, todo, key=keys, retries=TASK_RETRIES, pure=False),
                       todo, strict=True))
    failed = 0
    with tqdm(total=total, initial=total - len(todo), unit="run", desc=name,
              disable=not progress, dynamic_ncols=True) as bar:
        # The results are fetched by the client's event loop as the runs finish, while this
        # loop stores the previous ones.
        for future, result in as_completed(futures, with_results=True, raise_errors=False):
            spec = futures.pop(future)
            if future.status == "finished":
                outcome = result
            else:  # the task itself failed: e.g. its worker died ALLOWED_FAILURES times
                outcome = {"row": spec.row_head() | _failure(_task_error(future)),
                           "trace": None, "scenario_yaml": None}
            future.release()
            row = _store_run(outcome, spec, runs_dir)
            table.append(row)
            failed += row["status"] != "ok"
            bar.set_postfix(failed=failed, refresh=False)  # the bar redraws at its own rate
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
    files = study_results.write_summary(
        study_results.summarize(frame, scenarios, variants, pairs=set(bases)), out, title)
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
