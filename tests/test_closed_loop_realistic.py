"""Closed loops on the real plant (the full diagram: MultibodyPlant, valve, hydraulics) with
what the prediction-model loops leave out: sensors and delays, with and without the delay
compensator, and the real-time iteration against SNOPT (with the model exact and off).

Short runs of the stationary scenario: 3 s, from the level start through the first half of
the dip, whose reference is fastest at 2.5 s. No wall-clock deadline, so that each run is
the same on a loaded machine; the errors are the plant's edge against the scenario's own
reference (SimulationResult.world_error_m)."""

import functools

import numpy as np
import pytest

from dozer_drake.build.scenario_physics import desired_elevation
from dozer_drake.loading import load_scenario
from dozer_drake.simulation import simulate

DURATION_S = 3.0
BASE = {"duration_s": DURATION_S, "nmpc.timing.deadline_ms": ".inf"}
# Ideal sensors (no noise, bias or quantisation): what remains is the delays' effect alone,
# and a run is deterministic (the same as diagrams/delay_compensation.py's "ideal").
IDEAL_SENSORS = {
    "sensors.enabled": True, "sensors.pressure.bias_pa": [0.0, 0.0],
    "sensors.body.pitch_bias_rad": 0.0, "sensors.joint.rate_bias_rad_s": 0.0,
    "sensors.body.pitch_rate_bias_rad_s": 0.0, "sensors.joint.angle_noise_rad": 0.0,
    "sensors.joint.rate_noise_rad_s": 0.0, "sensors.joint.angle_resolution_rad": 0.0,
    "sensors.pressure.noise_pa": 0.0, "sensors.pressure.resolution_bits": 0,
    "sensors.body.pitch_noise_rad": 0.0, "sensors.body.pitch_rate_noise_rad_s": 0.0,
    "sensors.body.speed_noise_m_s": 0.0}
DELAYS = IDEAL_SENSORS | {"delays.measurement_s": 0.01, "delays.valve_dead_time_s": 0.02}
# The model's arm 20 % heavier than the plant's: the prediction from one sample to the next
# is then wrong by what the measurement shows.
MISMATCH = {"model_error": "{arm.mass_kg: 1.2}"}
RUNS = {
    "snopt": {},
    "rti": {"nmpc.solver": "!Rti {}"},
    "snopt mismatch": MISMATCH,
    "rti mismatch": MISMATCH | {"nmpc.solver": "!Rti {}"},
    "delays": DELAYS | {"delays.compensate": False},
    "delays compensated": DELAYS | {"delays.compensate": True},
}


@functools.cache
def _run(label: str):
    """The stationary scenario's run `label` (RUNS), once per session."""
    result = simulate(load_scenario("stationary", overrides=BASE | RUNS[label]))
    assert result.logs["time"][-1] == pytest.approx(DURATION_S)
    return result


def _max_error_m(result) -> float:
    return float(np.max(np.abs(result.world_error_m)))


def _rms_error_m(result) -> float:
    return float(np.sqrt(np.mean(result.world_error_m**2)))


def _max_reference_speed_m_s(scenario) -> float:
    """|dz_ref/dt| at most over the run, by differences of the scenario's reference on 1 ms."""
    t = np.arange(0.0, scenario.duration_s + 5e-4, 1e-3)
    return float(np.max(np.abs(np.diff(desired_elevation(scenario.reference)(t)))) / 1e-3)


# --- Sensors and delays, with and without the compensator ---------------------------------


def test_delay_compensation_on_the_plant_removes_most_of_the_delays_error():
    """Without compensation the NMPC plans from a state a old (the sensor's sample period
    and the bus) for a command that reaches the valve d later (the dead time): on a ramp of
    speed v the edge is about v D, D = a + d, past the state it planned from when its command
    acts, so the error the delays put in is of the order lag = v_max D (3.0 mm here). With
    the compensator the NMPC plans from the model's prediction over D, which is the plant's
    up to the model's smoothing and integration: the delays must leave a small part of the
    lag."""
    off, on = _run("delays"), _run("delays compensated")
    scenario = on.scenario
    delay_s = scenario.measurement_age_s() + scenario.delays.valve_dead_time_s
    speed = _max_reference_speed_m_s(scenario)
    # The dip from 1 s to 4 s is a cubic with zero end slopes (shape-preserving, between flat
    # knots): fastest at its middle, 1.5 * 0.15 m / 3 s (a check on the computation above).
    assert speed == pytest.approx(1.5 * 0.15 / 3.0, rel=1e-3)
    assert delay_s == pytest.approx(0.04)  # 10 ms sensor period + 10 ms bus + 20 ms dead time
    lag = speed * delay_s
    # The delays do act: uncompensated, the error is a good part of the lag (measured
    # 1.42 mm = 0.47 lag; 0.13 mm without sensors and delays), else the comparison is void.
    assert _max_error_m(off) > 0.25 * lag
    # Compensated: within a tenth of the lag, the delay-free loop's own error included
    # (measured 0.20 mm = 0.065 lag; 0.13 mm without sensors and delays).
    assert _max_error_m(on) <= 0.1 * lag
    # Measurably better than without: by at least a quarter of the lag in the max (measured
    # 1.22 mm = 0.41 lag; the runs are deterministic, so the difference is the compensator's,
    # and a quarter of the lag is more than three times the RTI-SNOPT gap on this run), and
    # in RMS by more than half (measured 0.075 against 0.89 mm).
    assert _max_error_m(off) - _max_error_m(on) >= 0.25 * lag
    assert _rms_error_m(on) <= 0.5 * _rms_error_m(off)


# --- The real-time iteration on the plant -------------------------------------------------

# The RTI takes one line-searched Gauss-Newton iteration per sample (in its preparation)
# where SNOPT converges: it may end short of SNOPT's optimum where the reference starts to
# move. Measured max / RMS, mm: exact model SNOPT 0.13 / 0.06, RTI 0.33 / 0.12 (its max at
# 1.2 s, the dip's start; over the whole 10 s run 0.333 against 0.359); mismatched model
# SNOPT 1.18 / 0.80, RTI 1.09 / 0.78. Margins: in the max, an eighth of the paper's 4 mm
# bound for this scenario (Fig. 5); in RMS, a tenth of the mismatch's own RMS error (SNOPT).
# An RTI whose command does not answer the measurement (the feedback phase's step or its
# state correction dropped: the preparation's plan, from the state predicted a sample
# earlier by the wrong model) is 0.30 mm RMS worse with the mismatch (measured); one that
# does not re-plan at all errs by centimetres.
RTI_MAX_MARGIN_M = 0.5e-3
RTI_RMS_MARGIN_M = 0.1e-3


@pytest.mark.parametrize("model", ["", " mismatch"], ids=["exact model", "mismatched model"])
def test_rti_on_the_plant_tracks_as_snopt_with_every_solve_after_the_first_prepared(model):
    snopt, rti = _run("snopt" + model), _run("rti" + model)
    assert _max_error_m(snopt) <= 4e-3  # the reference loop tracks (the paper's bound)
    assert _max_error_m(rti) <= _max_error_m(snopt) + RTI_MAX_MARGIN_M
    assert _rms_error_m(rti) <= _rms_error_m(snopt) + RTI_RMS_MARGIN_M
    # The edge went down the dip (the bounds are not met by standing still): at 3 s the
    # reference is 8.1 cm below its start.
    edge_z = rti.logs["edge_position"][:, 1]
    assert edge_z[0] - edge_z[-1] > 0.07
    log, settings = rti.solve_log, rti.scenario.nmpc.timing
    assert len(log) == round(DURATION_S / settings.sample_time_s)
    assert log.failures == 0
    # The first solve has no preparation (it runs its iterations at the measurement); every
    # later one is a feedback on the preparation made after the previous command, with no
    # rollout before its command.
    prepared = log.array("prepared")
    assert prepared[0] == 0 and np.all(prepared[1:] == 1)
    assert log.array("cost_evaluations")[0] >= 1
    assert np.all(log.array("cost_evaluations")[1:] == 0)
    assert np.all(log.array("preparation_rollouts") >= 1)
