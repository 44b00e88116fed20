"""PrescribedBodyMotion: computed-torque forces on the body joints, alone and in the diagram."""

import numpy as np
import pytest

from dozer_drake.build.machine import body_motion_source
from dozer_drake.scenario import BodyMotion, Scenario
from dozer_drake.simulation import simulate
from dozer_drake.systems.plant import PrescribedBodyMotion, named_state, velocity_indices

OMEGA = 30.0  # default correction frequency (rad/s): kp = OMEGA^2, kd = 2 OMEGA




def _driver_case(plant, q, v, pose, velocity, acceleration, applied):
    driver = PrescribedBodyMotion(plant)
    context = driver.CreateDefaultContext()
    driver.GetInputPort("plant_state").FixValue(context, named_state(plant, q, v))
    driver.GetInputPort("desired_pose").FixValue(context, pose)
    driver.GetInputPort("desired_velocity").FixValue(context, velocity)
    driver.GetInputPort("desired_acceleration").FixValue(context, acceleration)
    driver.GetInputPort("applied_force").FixValue(context, applied)
    return driver.GetOutputPort("generalized_force").Eval(context)


def _accelerations(plant, state, forces):
    """vdot = M^-1 (g + tau - C) at the given state, from the plant's dynamics terms."""
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, state)
    mass = plant.CalcMassMatrix(context)
    rhs = (plant.CalcGravityGeneralizedForces(context) + forces
           - plant.CalcBiasTerm(context))
    vdot = np.linalg.solve(mass, rhs)
    # The plant's own forward dynamics must agree.
    plant.get_applied_generalized_force_input_port().FixValue(context, forces)
    np.testing.assert_allclose(
        plant.EvalTimeDerivatives(context).CopyToVector()[plant.num_positions():], vdot,
        rtol=1e-9, atol=1e-9)
    return vdot


def _random_state(rng):
    """A random pose (body x, z, pitch, joint 1) and velocity inside the working range."""
    q = [rng.uniform(-3, 3), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3),
         rng.uniform(-0.2, 0.3)]
    return q, rng.uniform(-0.5, 0.5, 4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_on_track_body_reaches_desired_acceleration(plant, seed):
    rng = np.random.default_rng(seed)
    body_v, arm_v = velocity_indices(plant)
    q, v = _random_state(rng)
    desired_acc = rng.uniform(-2, 2, 3)
    applied = np.zeros(4)
    applied[arm_v] = rng.uniform(5e4, 1.5e5)  # hydraulic torque on joint 1
    # Body exactly on its prescribed pose and velocity: the PD correction vanishes.
    forces = _driver_case(plant, q, v, q[:3], v[:3], desired_acc, applied)
    assert forces[arm_v] == 0.0
    state = named_state(plant, q, v)
    vdot = _accelerations(plant, state, applied + forces)
    np.testing.assert_allclose(vdot[body_v], desired_acc, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", [3, 4])
def test_off_track_body_gets_pd_corrected_acceleration(plant, seed):
    rng = np.random.default_rng(seed)
    body_v, arm_v = velocity_indices(plant)
    q, v = _random_state(rng)
    pose = np.array(q[:3]) + rng.uniform(-1e-3, 1e-3, 3)
    velocity = v[:3] + rng.uniform(-1e-2, 1e-2, 3)
    desired_acc = rng.uniform(-2, 2, 3)
    applied = rng.uniform(-1e4, 1e4, 4)  # any other forces, e.g. an edge load on every joint
    forces = _driver_case(plant, q, v, pose, velocity, desired_acc, applied)
    assert forces[arm_v] == 0.0
    vdot = _accelerations(plant, named_state(plant, q, v), applied + forces)
    expected = (desired_acc + OMEGA**2 * (pose - np.array(q[:3]))
                + 2 * OMEGA * (velocity - v[:3]))
    np.testing.assert_allclose(vdot[body_v], expected, rtol=0, atol=1e-9)


def test_static_machine_forces_by_hand(plant):
    """Level body at rest, arm at theta1 = 0 held by a hydraulic torque m g d: nothing
    accelerates, so the body joints carry the weight statically (masses from the model file)."""
    body_v, arm_v = velocity_indices(plant)
    applied = np.zeros(4)
    applied[arm_v] = 3200 * 9.81 * 2.85
    forces = _driver_case(plant, [0, 0, 0, 0], np.zeros(4), np.zeros(3), np.zeros(3),
                          np.zeros(3), applied)
    # x: nothing horizontal. z: z carriage (1 kg) + tractor (17 000 kg) + arm and blade (3200 kg).
    assert forces[body_v[0]] == pytest.approx(0.0, abs=1e-8)
    assert forces[body_v[1]] == pytest.approx((1.0 + 17000.0 + 3200.0) * 9.81, rel=1e-12)
    # pitch (axis -y, positive nose up): balances the weight moments about the body origin,
    # tractor centre of mass at x = -0.3 m, arm's at x = -0.20 + 2.85 m.
    assert forces[body_v[2]] == pytest.approx(
        9.81 * (3200.0 * (-0.20 + 2.85) - 17000.0 * 0.3), rel=1e-12)


MOVING = BodyMotion(times_s=[0.0, 1.0, 2.0, 3.5], x_m=[0.0, 0.0, 0.0, 0.0],
                    z_m=[0.0, 0.05, -0.03, 0.0], pitch_rad=[0.0, 0.04, -0.03, 0.0],
                    speed_m_s=1.0)


def test_full_diagram_body_follows_prescribed_motion():
    scenario = Scenario(name="moving_body", duration_s=2.5, body_motion=MOVING)
    result = simulate(scenario)
    times = result.logs["time"]
    assert times[-1] == pytest.approx(2.5)
    source = body_motion_source(scenario)
    expected = np.array([source.evaluate(t, 0) for t in times])
    # Bound: 1e-5 m / 1e-5 rad. The body follows by computed torque; its only error is the
    # integrator's (RK3, accuracy 1e-4, corrected by the 30 rad/s PD), about 1e-7 in practice.
    np.testing.assert_allclose(result.logs["body_pose"], expected, rtol=0, atol=1e-5)
    # The motion is not trivial: the body really pitched, rose and drove 2.5 m.
    assert np.ptp(result.logs["body_pose"][:, 1]) > 0.05
    assert np.ptp(result.logs["body_pose"][:, 2]) > 0.04
    assert result.logs["body_pose"][-1, 0] == pytest.approx(2.5, abs=1e-5)


def test_full_diagram_body_follows_past_the_last_knot():
    motion = BodyMotion(times_s=[0.0, 1.0, 1.5], x_m=[0.0, 0.0, 0.0], z_m=[0.0, 0.05, -0.03],
                        pitch_rad=[0.0, 0.04, -0.03], speed_m_s=1.0)
    scenario = Scenario(name="past_knots", duration_s=2.5, body_motion=motion)
    result = simulate(scenario)
    source = body_motion_source(scenario)
    expected = np.array([source.evaluate(t, 0) for t in result.logs["time"]])
    # Same 1e-5 m / 1e-5 rad bound as inside the knot span.
    np.testing.assert_allclose(result.logs["body_pose"], expected, rtol=0, atol=1e-5)
