"""The state estimator's update time (`estimator_rows`, `format_estimator`): one EKF update
(`model.ekf.advance`: the prediction, the IMU channels and the world messages due, a late one
re-propagated over the samples since its stamp) on the trench scenario's filter with the
`sensing` study's settings, per sensor suite, against the time it runs in: the sensors' sample
period and the NMPC's sample (the updates in one NMPC sample, at their p99, against the
NMPC's deadline, or its sample time without one).

The messages are synthetic (a world message every 10 samples, stamped two samples before it
is applied, as the laser's and the GNSS's latencies make them): the filter's cost does not
depend on the values, only on how many updates and re-propagated samples there are.
"""

from __future__ import annotations

import math
import time

import numpy as np

SUITES = ("imu_only", "laser", "gnss_blade", "gnss_cab")


def update_times_us(suite: str, samples: int = 2000) -> tuple[np.ndarray, np.ndarray, dict]:
    """Wall and CPU (this process's) time of each of `samples` updates (us), and the timing
    context {sample_period_s, nmpc_sample_s, nmpc_deadline_ms}. On a loaded machine the wall
    time's tail is the scheduler's, the CPU time's the filter's."""
    from dozer_drake.build.estimation import ekf_model
    from dozer_drake.loading import load_scenario, load_study
    from dozer_drake.model import ekf

    study = load_study("sensing")
    scenario = load_scenario("trench", overrides=dict(study.overrides)
                             | dict(study.variants[suite]))
    model, P0 = ekf_model(scenario)
    rng = np.random.default_rng(0)
    imu = np.zeros(len(ekf.IMU))
    memory = ekf.initial_memory(model, 0, np.zeros(ekf.N), P0, imu)
    held = [np.array([-1.0] + [0.0] * (2 if s.kind == "laser" else 3 * s.antennas))
            for s in model.world]
    wall, cpu = [], []
    for k in range(1, samples + 1):
        if k % 10 == 2:  # a message stamped two samples ago: re-propagated over two samples
            held = []
            for s in model.world:
                size = 2 if s.kind == "laser" else 3 * s.antennas
                values = 1e-3 * rng.standard_normal(size)
                if s.kind == "laser":
                    values[1] = 1.0
                else:
                    values[2::3] = 1.0
                    values[0::3] += 2.9
                    values[1::3] += 3.2 if s.mount == "arm" else 3.3
                held.append(np.concatenate([[(k - 2) * model.h], values]))
        imu = 1e-4 * rng.standard_normal(len(ekf.IMU))
        start, start_cpu = time.perf_counter(), time.process_time()
        memory = ekf.advance(model, memory, imu, held)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    timing = scenario.nmpc.timing
    context = {"sample_period_s": model.h, "nmpc_sample_s": timing.sample_time_s,
               "nmpc_deadline_ms": timing.deadline_ms}
    return 1e6 * np.array(wall), 1e6 * np.array(cpu), context


def estimator_rows(suites=SUITES, samples: int = 2000) -> list[dict]:
    """Per suite: the update's wall and CPU median and p99 (us), the updates per NMPC sample
    and their share of its budget at the CPU p99 (the budget: the NMPC's deadline as the
    scenario sets it, finite; its sample time otherwise)."""
    rows = []
    for suite in suites:
        wall, cpu, context = update_times_us(suite, samples)
        per_nmpc = round(context["nmpc_sample_s"] / context["sample_period_s"])
        deadline = context["nmpc_deadline_ms"]
        budget_ms = deadline if math.isfinite(deadline) else 1e3 * context["nmpc_sample_s"]
        p99_cpu = float(np.percentile(cpu, 99))
        rows.append({"suite": suite, "samples": samples,
                     "wall_us_median": float(np.median(wall)),
                     "wall_us_p99": float(np.percentile(wall, 99)),
                     "cpu_us_median": float(np.median(cpu)), "cpu_us_p99": p99_cpu,
                     "updates_per_nmpc_sample": per_nmpc, "budget_ms": budget_ms,
                     "budget_share_p99": per_nmpc * p99_cpu * 1e-3 / budget_ms})
    return rows


def format_estimator(rows: list[dict]) -> str:
    """The rows as a text table."""
    lines = [f"EKF update (trench, sensing study settings; {rows[0]['samples']} updates per "
             "suite; us): the updates of one NMPC sample at the CPU p99 against its budget",
             f"{'suite':<12} {'wall med':>9} {'wall p99':>9} {'cpu med':>8} {'cpu p99':>8} "
             f"{'per NMPC':>8} {'budget':>8}"]
    for r in rows:
        lines.append(f"{r['suite']:<12} {r['wall_us_median']:9.0f} {r['wall_us_p99']:9.0f} "
                     f"{r['cpu_us_median']:8.0f} {r['cpu_us_p99']:8.0f} "
                     f"{r['updates_per_nmpc_sample']:8d} "
                     f"{100 * r['budget_share_p99']:6.1f} %")
    return "\n".join(lines)
