"""LoadObserver (dozer_drake.systems.load_observer): the estimate's first-order response to a known
load, its fixed point for inputs consistent with the plant's dynamics, and closed-loop runs with
the NMPC (a 20 kN edge load on a still body; no load on a pitching, accelerating body).

The observer's momentum is J_b theta1_dot (physics.body_motion_torque carries the body's pitch
acceleration), and it uses the plant-like friction band by default (the NMPC's wider 5 mm/s band
would take a creeping piston's friction for load).
"""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dozer_drake.build.machine import body_motion_source
from dozer_drake.model import physics
from dozer_drake.nmpc_settings import PredictionModelSettings
from dozer_drake.parameters import MachineParams
from dozer_drake.scenario import BodyMotion, EdgeLoad, Estimator, Reference, Scenario
from dozer_drake.simulation import simulate
from dozer_drake.systems.load_observer import LoadObserver
from dozer_drake.systems.plant import named_state, velocity_indices

P = MachineParams()
ARM, CYL = P.arm, P.cylinder
# The prediction model's friction band.
NMPC_SMOOTHING_M_S = PredictionModelSettings().friction_smoothing_m_s
PLANT_SMOOTHING_M_S = CYL.friction_regularization_m_s
LOAD_N = 2.0e4
LOAD_TORQUE_NM = 67.0e3  # 20 kN at the edge's 3.35 m lever near theta1 = 0


def _hydraulic_torque(theta, theta_dot, p_a, p_b, smoothing=None):
    x = physics.piston_position(ARM, CYL, theta)
    x_dot = physics.moment_arm(ARM, theta) * theta_dot
    force = physics.cylinder_force(CYL, p_a, p_b, x, x_dot, smoothing)
    return physics.joint_torque(ARM, CYL, theta, force)


def _pressures_for_torque(theta, torque, p_a=5.0e6):
    """[p_a, p_b] whose hydraulic torque at rest is `torque` (no friction at rest)."""
    force = torque / (CYL.count * physics.moment_arm(ARM, theta))
    return p_a, (p_a * CYL.area_a_m2 - force) / CYL.area_b_m2


def _observer_diagram(observer, inputs):
    """The observer fed by ConstantVectorSources, its outputs exported."""
    builder = DiagramBuilder()
    builder.AddSystem(observer)
    for name, value in inputs.items():
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, dtype=float)))
        builder.Connect(source.get_output_port(), observer.GetInputPort(name))
    for name in ("tau_ext", "tau_unmodelled"):
        builder.ExportOutput(observer.GetOutputPort(name), name)
    return builder.Build()


@pytest.mark.parametrize("theta, load, pitch, bandwidth", [
    (0.05, 6.7e4, 0.0, 8.0),
    (-0.15, 3.0e4, 0.0, 20.0),
    (0.2, -2.0e4, 0.1, 4.0),  # pushing the blade up, body pitched nose up and still
])
def test_constant_load_estimate_is_a_first_order_lag(theta, load, pitch, bandwidth):
    """Arm held still by a load tau: the pressures' torque plus gravity equals tau, and the
    estimate from zero is tau (1 - exp(-K t))."""
    torque = load - physics.gravity_torque(ARM, theta, pitch)
    p_a, p_b = _pressures_for_torque(theta, torque)
    assert 0 < p_b < CYL.relief_pressure_pa
    assert _hydraulic_torque(theta, 0.0, p_a, p_b) + physics.gravity_torque(
        ARM, theta, pitch) == pytest.approx(load, rel=1e-12)
    observer = LoadObserver(P, bandwidth, NMPC_SMOOTHING_M_S)
    diagram = _observer_diagram(observer, {
        "joint_state": [theta, 0.0], "pressures": [p_a, p_b], "body_pose": [1.0, -0.2, pitch],
        "body_velocity": [0.0, 0.0, 0.0], "body_acceleration": [0.0, 0.0, 0.0]})
    simulator = Simulator(diagram)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta5", accuracy=1e-12,
                                         max_step_size=0.01), simulator)
    context = simulator.get_mutable_context()
    observer.initialize(observer.GetMyMutableContextFromRoot(context))
    assert diagram.GetOutputPort("tau_ext").Eval(context)[0] == 0.0
    for t in sorted([0.02, 0.1, 0.5 / bandwidth, 1.0 / bandwidth, 3.0 / bandwidth,
                     8.0 / bandwidth]):
        simulator.AdvanceTo(t)
        expected = load * (1.0 - math.exp(-bandwidth * t))
        # Bound: 1e-9 of the load, the integrator's accuracy on this linear ODE.
        assert diagram.GetOutputPort("tau_ext").Eval(context)[0] == pytest.approx(
            expected, abs=1e-9 * abs(load))
        # A still body has no body-motion torque: all of the estimate is unmodelled.
        assert diagram.GetOutputPort("tau_unmodelled").Eval(context)[0] == pytest.approx(
            expected, abs=1e-9 * abs(load))


def test_unmodelled_output_is_the_estimate_minus_the_body_motion_torque():
    observer = LoadObserver(P, 8.0, NMPC_SMOOTHING_M_S)
    context = observer.CreateDefaultContext()
    theta, pose, velocity = 0.05, [2.0, -0.1, -0.04], [1.0, -0.1, 0.05]
    acceleration = [0.5, -2.0, 0.3]
    for name, value in (("joint_state", [theta, 0.02]), ("pressures", [6.0e6, 4.0e6]),
                        ("body_pose", pose), ("body_velocity", velocity),
                        ("body_acceleration", acceleration)):
        observer.GetInputPort(name).FixValue(context, value)
    context.SetContinuousState([observer.measured_momentum(context) + 500.0])  # estimate 8 K N m
    estimate = observer.GetOutputPort("tau_ext").Eval(context)[0]
    assert estimate == pytest.approx(8.0 * 500.0, rel=1e-12)
    body = physics.body_motion_torque(ARM, theta, pose[2], velocity[2], np.array(acceleration))
    assert abs(body) > 1e3
    assert observer.GetOutputPort("tau_unmodelled").Eval(context)[0] == pytest.approx(
        estimate - body, rel=1e-12)




def _fixed_point(plant, observer, theta, theta_dot, pose, velocity, acceleration, p_a, p_b,
                 load):
    """The torque the observer's estimate converges to for inputs consistent with the plant.

    The plant's arm acceleration follows from its own equations (M, C, g of the
    MultibodyPlant, the body's acceleration prescribed, the plant's hydraulic torque with its
    1 mm/s friction band, the load on joint 1). The estimate obeys
    d tau_hat / dt = K (tau_known - dh/dt - tau_hat), so it converges to tau_known - dh/dt:
    tau_known is the state derivative with a zero estimate (h_hat = h), and dh/dt is
    measured_momentum evaluated at the accelerations (it is linear in the rates).
    """
    plant_context = plant.CreateDefaultContext()
    body_v, arm_v = velocity_indices(plant)
    plant.SetPositionsAndVelocities(plant_context, named_state(
        plant, [*pose, theta], [*velocity, theta_dot]))
    mass = plant.CalcMassMatrix(plant_context)
    rhs = plant.CalcGravityGeneralizedForces(plant_context) - plant.CalcBiasTerm(plant_context)
    rhs_arm = rhs[arm_v] + _hydraulic_torque(theta, theta_dot, p_a, p_b) - load
    theta_ddot = (rhs_arm - mass[arm_v, body_v] @ np.asarray(acceleration)) / mass[arm_v, arm_v]

    context = observer.CreateDefaultContext()

    def fix(joint_rates, body_rates):
        for name, value in (("joint_state", [theta, joint_rates]), ("pressures", [p_a, p_b]),
                            ("body_pose", pose), ("body_velocity", body_rates),
                            ("body_acceleration", acceleration)):
            observer.GetInputPort(name).FixValue(context, value)

    fix(theta_ddot, acceleration)
    momentum_rate = observer.measured_momentum(context)
    fix(theta_dot, velocity)
    observer.initialize(context)
    tau_known = observer.EvalTimeDerivatives(context).CopyToVector()[0]
    return tau_known - momentum_rate


@pytest.mark.parametrize("pose, velocity, acceleration", [
    ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
    ([1.0, -0.1, 0.08], [1.0, -0.2, 0.0], [0.0, 0.0, 0.0]),
    ([1.0, -0.1, -0.05], [1.0, -0.3, 0.1], [2.0, -1.5, 0.0]),  # accelerating, no pitch accel.
    ([1.0, -0.1, -0.05], [1.0, -0.3, 0.1], [2.0, -1.5, 0.3]),
    ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -0.2]),
])
def test_fixed_point_is_the_true_load_on_a_moving_body(plant, pose, velocity, acceleration):
    """The piston moves fast (0.1 rad/s, 0.23 m/s) so both friction bands are saturated and
    only the body-motion terms are under test."""
    observer = LoadObserver(P, 8.0, NMPC_SMOOTHING_M_S)
    load = 4.0e4
    settled = _fixed_point(plant, observer, 0.05, 0.1, pose, velocity, acceleration, 8.0e6,
                           3.0e6, load)
    # Bound: 1e-9 of the load (round-off of the mass-matrix solve); the observer's error
    # would be J_b pitch_ddot = 28 000 N m per rad/s^2.
    assert settled == pytest.approx(load, rel=1e-9)


@pytest.mark.parametrize("smoothing_m_s", [None, PLANT_SMOOTHING_M_S])
def test_fixed_point_with_a_slow_piston(plant, smoothing_m_s):
    """The piston creeping at 1 mm/s (body still): the plant's friction is 76 % developed,
    a 5 mm/s band's 20 %; the difference, 2 x 1.1 kN x 2.3 m = 5.2 kN m, is 8 % of the load."""
    theta = 0.05
    theta_dot = 1.0e-3 / abs(physics.moment_arm(ARM, theta))
    observer = LoadObserver(P, 8.0, smoothing_m_s)
    load = LOAD_TORQUE_NM
    p_a, p_b = _pressures_for_torque(theta, load - physics.gravity_torque(ARM, theta))
    settled = _fixed_point(plant, observer, theta, theta_dot, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0], p_a, p_b, load)
    # Bound: 1e-3 of the load.
    assert settled == pytest.approx(load, rel=1e-3)


# ---------------------------------------------------------------------------------------------
# Closed loop: the full diagram with the NMPC (about 5 and 12 s of wall time).

BANDWIDTH_RAD_S = 8.0
SETTLE_S = 4.0 / BANDWIDTH_RAD_S  # exp(-4) = 1.8 % of a step left
LOAD_BOUND = 0.03
STILL_BOUND_NM = 0.02 * LOAD_TORQUE_NM  # 1340 N m


@pytest.fixture(scope="module")
def loaded_run():
    """20 kN down on the edge from t = 0, still body, the edge held at a constant height."""
    scenario = Scenario(
        name="observer_load", duration_s=1.5, controller="nmpc",
        estimator=Estimator(enabled=True, bandwidth_rad_s=BANDWIDTH_RAD_S),
        edge_load=EdgeLoad(downward_force_n=LOAD_N), start_on_reference=True,
        initial_pressure_a_pa=5.0e6,
        reference=Reference(domain="time", at=[0.0], elevation_m=[0.03]))
    return simulate(scenario)


@pytest.fixture(scope="module")
def moving_run():
    """No load; the body at 1 m/s descends 0.12 m and pitches 0.05 rad nose down over 1 s,
    while the NMPC holds the edge at a constant height."""
    motion = BodyMotion(times_s=[0.0, 0.25, 1.25, 2.0], x_m=[0.0] * 4,
                        z_m=[0.0, 0.0, -0.12, -0.12], pitch_rad=[0.0, 0.0, -0.05, -0.05],
                        speed_m_s=1.0)
    scenario = Scenario(
        name="observer_moving_body", duration_s=2.0, controller="nmpc",
        estimator=Estimator(enabled=True, bandwidth_rad_s=BANDWIDTH_RAD_S),
        start_on_reference=True, initial_pressure_a_pa=5.0e6, body_motion=motion,
        reference=Reference(domain="time", at=[0.0], elevation_m=[0.03]))
    return simulate(scenario)


def _true_load_torque(result, plant):
    _, arm_v = velocity_indices(plant)
    return -result.logs["edge_generalized_force"][:, arm_v]


@pytest.mark.slow
def test_load_estimate_converges_once_the_joint_settles(loaded_run, plant):
    logs = loaded_run.logs
    true = _true_load_torque(loaded_run, plant)
    assert true[-1] == pytest.approx(LOAD_TORQUE_NM, rel=2e-3)
    late = logs["time"] >= 2 * SETTLE_S
    # Bound: 1 % from 8/K on (measured: 0.3 % at 1.0 s, 0.01 % at 1.5 s), once the piston has
    # stopped and neither friction band matters.
    error = np.abs(logs["tau_ext_estimate"][late, 0] - true[late])
    assert np.max(error) < 0.01 * LOAD_TORQUE_NM


@pytest.mark.slow
def test_load_estimate_within_3_percent_after_4_time_constants(loaded_run, plant):
    logs = loaded_run.logs
    true = _true_load_torque(loaded_run, plant)
    after = logs["time"] >= SETTLE_S
    # Bound: 3 % from 4/K = 0.5 s on: exp(-4) = 1.8 % of the step is left at 0.5 s, and the
    # rest of the 3 % allows for the NMPC moving the joint while the estimate settles.
    relative = np.abs(logs["tau_ext_estimate"][after, 0] - true[after]) / np.abs(true[after])
    assert np.max(relative) < LOAD_BOUND


def _body_motion_torque_along(result):
    """physics.body_motion_torque along the run: what an observer without the body-motion term
    would take for load."""
    logs = result.logs
    source = body_motion_source(result.scenario)
    velocity = np.array([source.evaluate(t, 1) for t in logs["time"]])
    acceleration = np.array([source.evaluate(t, 2) for t in logs["time"]])
    np.testing.assert_allclose(logs["body_pose"],
                               [source.evaluate(t, 0) for t in logs["time"]], atol=1e-6)
    return physics.body_motion_torque(result.scenario.plant.arm, logs["joint_state"][:, 0],
                                      logs["body_pose"][:, 2], velocity[:, 2], acceleration.T)


@pytest.mark.slow
def test_body_motion_would_be_a_large_false_load(moving_run):
    # Bound: the peak exceeds 5x the estimate's bound, so the next test is meaningful
    # (measured: 9.3 kN m, 6.9x).
    assert np.max(np.abs(_body_motion_torque_along(moving_run))) > 5 * STILL_BOUND_NM


@pytest.mark.slow
def test_body_motion_is_not_taken_for_load(moving_run):
    logs = moving_run.logs
    after = logs["time"] >= 0.2
    # Bound: 2 % of the 20 kN load's torque (1340 N m) after 0.2 s (the NMPC's first moves).
    assert np.max(np.abs(logs["tau_ext_estimate"][after, 0])) < STILL_BOUND_NM
