"""The dozer MultibodyPlant (model file), BladeEdgeSensor, EdgeForceToGeneralized and
check_plant_matches, against hand kinematics and eq. (1)."""

import math

import numpy as np
import pytest

from dozer_drake.model import physics
from dozer_drake.parameters import ArmParams
from dozer_drake.units import GRAVITY_M_S2
from dozer_drake.systems.plant import (
    BladeEdgeSensor,
    EdgeForceToGeneralized,
    check_plant_matches,
    named_state,
    position_indices,
    velocity_indices,
)

ARM = ArmParams()
J1_IN_BODY = np.array([-0.20, 0.65])
EDGE_IN_ARM = np.array([3.35, -0.62])


def _rot(angle):
    """2D counter-clockwise rotation of [x, z] (positive angles raise the nose / blade)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _edge_by_hand(x, z, pitch, theta):
    return np.array([x, z]) + _rot(pitch) @ (J1_IN_BODY + _rot(theta) @ EDGE_IN_ARM)


def _joint1_by_hand(x, z, pitch):
    return np.array([x, z]) + _rot(pitch) @ J1_IN_BODY


def _random_states(n, seed=7):
    rng = np.random.default_rng(seed)
    # [x, z, pitch, theta1], [x_dot, z_dot, pitch_dot, theta1_dot]
    q = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-0.5, 0.5, n),
                         rng.uniform(-0.4, 0.4, n), rng.uniform(-0.2, 0.3, n)])
    v = rng.uniform(-0.5, 0.5, (n, 4))
    return q, v




def test_model_structure(plant):
    assert plant.num_positions() == 4 and plant.num_velocities() == 4
    body_q, arm_q = position_indices(plant)
    body_v, arm_v = velocity_indices(plant)
    assert sorted(body_q + [arm_q]) == [0, 1, 2, 3]
    assert sorted(body_v + [arm_v]) == [0, 1, 2, 3]
    assert arm_q == plant.GetJointByName("joint1").position_start()


def test_check_plant_matches_defaults(plant):
    check_plant_matches(plant, ArmParams())  # raises if not


@pytest.mark.parametrize("changes, field_name", [
    ({"mass_kg": 3000.0}, "mass_kg"),
    ({"com_distance_m": 2.9}, "com_distance_m"),
    ({"inertia_about_joint_kg_m2": 29000.0}, "inertia_about_joint_kg_m2"),
    ({"edge_position_in_arm_m": [3.30, -0.62]}, r"edge_position_in_arm_m\[0\]"),
    ({"edge_position_in_arm_m": [3.35, -0.60]}, r"edge_position_in_arm_m\[1\]"),
    ({"joint_position_in_body_m": [-0.25, 0.65]}, r"joint_position_in_body_m\[0\]"),
    ({"joint_position_in_body_m": [-0.20, 0.70]}, r"joint_position_in_body_m\[1\]"),
])
def test_check_plant_matches_names_the_mismatched_field(plant, changes, field_name):
    with pytest.raises(ValueError, match=rf"ArmParams\.{field_name}"):
        check_plant_matches(plant, ArmParams(**changes))


def test_blade_edge_world_position_by_hand_kinematics(plant):
    sensor = BladeEdgeSensor(plant)
    context = sensor.CreateDefaultContext()
    plant_context = plant.CreateDefaultContext()
    edge = plant.GetFrameByName("blade_edge")
    q_all, v_all = _random_states(6)
    for q, v in zip(q_all, v_all, strict=True):
        plant.SetPositionsAndVelocities(plant_context, named_state(plant, q, v))
        sensor.GetInputPort("body_poses").FixValue(
            context, plant.get_body_poses_output_port().Eval(plant_context))
        position = sensor.GetOutputPort("edge_position").Eval(context)
        np.testing.assert_allclose(position, _edge_by_hand(*q), rtol=0, atol=1e-12)
        # Bit for bit the frame's own pose in the world (what the sensor computed before it
        # read the plant's body poses: the logged edge does not change).
        in_world = edge.CalcPoseInWorld(plant_context).translation()
        np.testing.assert_array_equal(position, in_world[[0, 2]])


def test_each_context_keeps_its_own_plant_state(plant):
    """The plant Context these systems evaluate in lives in each of their Contexts: two
    Contexts (one a clone of the other) at different plant states, their edge forces changed
    in turn so that each output is recomputed from its own cached plant Context, each give
    what a fresh Context at their state gives."""
    mapper = EdgeForceToGeneralized(plant)
    state_port, force_port = mapper.GetInputPort("plant_state"), mapper.GetInputPort("edge_force")
    output = mapper.GetOutputPort("generalized_force")
    (q_a, q_b), (v_a, v_b) = _random_states(2, seed=11)
    states = [named_state(plant, q_a, v_a), named_state(plant, q_b, v_b)]
    first = mapper.CreateDefaultContext()
    state_port.FixValue(first, states[0])
    force_port.FixValue(first, [0.0, -1.0])
    output.Eval(first)
    second = first.Clone()
    state_port.FixValue(second, states[1])

    def fresh(state, force):
        context = mapper.CreateDefaultContext()
        state_port.FixValue(context, state)
        force_port.FixValue(context, force)
        return output.Eval(context)

    for force in ([1.0e3, -2.0e4], [-5.0e3, 4.0e3]):
        for context, state in ((first, states[0]), (second, states[1])):
            force_port.FixValue(context, force)
            np.testing.assert_array_equal(output.Eval(context), fresh(state, force))
    assert not np.allclose(fresh(states[0], [0.0, 1.0]), fresh(states[1], [0.0, 1.0]))


def test_arm_mass_properties_in_plant(plant):
    context = plant.CreateDefaultContext()
    _, arm_v = velocity_indices(plant)
    for theta in (-0.2, 0.0, 0.25):
        plant.SetPositionsAndVelocities(context, named_state(plant, [0, 0, 0, theta],
                                                              np.zeros(4)))
        mass = plant.CalcMassMatrix(context)
        assert mass[arm_v, arm_v] == pytest.approx(28000.0, rel=1e-12)
        gravity = plant.CalcGravityGeneralizedForces(context)
        assert gravity[arm_v] == pytest.approx(-3200 * GRAVITY_M_S2 * 2.85 * math.cos(theta),
                                               rel=1e-12)


@pytest.mark.parametrize("theta, theta_dot, tau, pitch", [
    (0.0, 0.0, 9.0e4, 0.0), (0.2, 0.3, 1.5e5, 0.0), (-0.15, -0.2, 2.0e4, 0.0),
    (0.1, 0.1, 8.0e4, 0.2),
])
def test_arm_acceleration_with_still_body_is_eq_1(plant, theta, theta_dot, tau, pitch):
    """With the body held still (its joints take whatever forces keep them at rest), the arm's
    acceleration from the plant's forward dynamics equals eq. (1)."""
    context = plant.CreateDefaultContext()
    body_v, arm_v = velocity_indices(plant)
    plant.SetPositionsAndVelocities(
        context, named_state(plant, [0.3, -0.1, pitch, theta], [0, 0, 0, theta_dot]))
    mass = plant.CalcMassMatrix(context)
    gravity = plant.CalcGravityGeneralizedForces(context)
    bias = plant.CalcBiasTerm(context)
    # Eq. (1), with the body pitch added to the arm's world angle in the gravity term.
    expected = (tau + physics.gravity_torque(ARM, theta, pitch)) / ARM.inertia_about_joint_kg_m2
    if pitch == 0.0:
        assert expected == pytest.approx(physics.joint_acceleration(ARM, tau, theta), rel=1e-14)
        assert expected == pytest.approx(
            (tau - 3200 * 9.81 * 2.85 * math.cos(theta)) / 28000.0, rel=1e-12)
    # Arm row of M vdot + C = g + tau with zero body acceleration.
    from_rows = (tau + gravity[arm_v] - bias[arm_v]) / mass[arm_v, arm_v]
    assert from_rows == pytest.approx(expected, rel=1e-9)
    # Forward dynamics: body forces that hold the body still given that arm acceleration.
    forces = np.zeros(4)
    forces[arm_v] = tau
    forces[body_v] = mass[np.ix_(body_v, [arm_v])][:, 0] * expected - gravity[body_v] + bias[body_v]
    plant.get_applied_generalized_force_input_port().FixValue(context, forces)
    vdot = plant.EvalTimeDerivatives(context).CopyToVector()[plant.num_positions():]
    assert vdot[arm_v] == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(vdot[body_v], np.zeros(3), atol=1e-9)


def test_edge_force_downward_gives_lever_arm_torque(plant):
    system = EdgeForceToGeneralized(plant)
    context = system.CreateDefaultContext()
    body_v, arm_v = velocity_indices(plant)
    force = 2.0e4
    q_all, v_all = _random_states(5, seed=11)
    for q, v in zip(q_all, v_all, strict=True):
        system.GetInputPort("plant_state").FixValue(context, named_state(plant, q, v))
        system.GetInputPort("edge_force").FixValue(context, [0.0, -force])
        generalized = system.GetOutputPort("generalized_force").Eval(context)
        edge = _edge_by_hand(*q)
        lever = edge[0] - _joint1_by_hand(*q[:3])[0]
        assert generalized[arm_v] == pytest.approx(-force * lever, rel=1e-10)
        # Body joints: no x force, -F on the vertical prismatic joint, and on the pitch joint
        # the lever arm from the body origin.
        assert generalized[body_v[0]] == pytest.approx(0.0, abs=1e-9)
        assert generalized[body_v[1]] == pytest.approx(-force, rel=1e-12)
        assert generalized[body_v[2]] == pytest.approx(-force * (edge[0] - q[0]), rel=1e-10)


def test_edge_force_general_direction_is_moment_about_joint_axis(plant):
    system = EdgeForceToGeneralized(plant)
    context = system.CreateDefaultContext()
    _, arm_v = velocity_indices(plant)
    q_all, v_all = _random_states(4, seed=3)
    f = np.array([-3.0e4, 1.2e4])
    for q, v in zip(q_all, v_all, strict=True):
        system.GetInputPort("plant_state").FixValue(context, named_state(plant, q, v))
        system.GetInputPort("edge_force").FixValue(context, f)
        r = _edge_by_hand(*q) - _joint1_by_hand(*q[:3])
        # Moment about the joint axis (-y) of the force at r, both in the x-z plane.
        moment = np.cross([r[0], 0.0, r[1]], [f[0], 0.0, f[1]]) @ np.array([0.0, -1.0, 0.0])
        generalized = system.GetOutputPort("generalized_force").Eval(context)
        assert generalized[arm_v] == pytest.approx(moment, rel=1e-10)


def test_arm_mass_properties_set_as_context_parameters(plant):
    """Other ArmParams through the plant's Context (not the model file): the mass matrix's arm
    entry is J_b and the gravity torque -m g d cos(theta), by hand; the default context keeps
    the file's values, and check_plant_matches reads the context it is given."""
    from dozer_drake.systems.plant import set_arm_mass_properties

    arm = ArmParams(mass_kg=4100.0, com_distance_m=3.05, inertia_about_joint_kg_m2=41000.0)
    context = plant.CreateDefaultContext()
    set_arm_mass_properties(plant, context, arm)
    _, arm_v = velocity_indices(plant)
    for theta in (-0.2, 0.0, 0.25):
        plant.SetPositions(context, named_state(plant, [0, 0, 0, theta], np.zeros(4))[:4])
        assert plant.CalcMassMatrix(context)[arm_v, arm_v] == pytest.approx(41000.0, rel=1e-12)
        assert plant.CalcGravityGeneralizedForces(context)[arm_v] == pytest.approx(
            -4100.0 * GRAVITY_M_S2 * 3.05 * math.cos(theta), rel=1e-12)
    check_plant_matches(plant, arm, context)  # raises if not
    with pytest.raises(ValueError, match="mass_kg"):
        check_plant_matches(plant, arm)
    default = plant.CreateDefaultContext()
    assert plant.CalcMassMatrix(default)[arm_v, arm_v] == pytest.approx(28000.0, rel=1e-12)


def test_edge_force_on_blade_is_the_plants_j_transpose_f(plant):
    """The edge load applied as the plant's spatial force (EdgeForceOnBlade) accelerates the
    plant as the same load applied as EdgeForceToGeneralized's J^T F (checked by hand above)."""
    from dozer_drake.systems.plant import EdgeForceOnBlade

    spatial, mapper = EdgeForceOnBlade(plant), EdgeForceToGeneralized(plant)
    spatial_context, mapper_context = spatial.CreateDefaultContext(), mapper.CreateDefaultContext()
    q_all, v_all = _random_states(4, seed=5)
    for (q, v), f in zip(zip(q_all, v_all, strict=True),
                         ([0.0, -2e4], [-3e4, 1.2e4], [1e4, 5e3], [0.0, 0.0]), strict=True):
        state = named_state(plant, q, v)
        spatial.GetInputPort("edge_force").FixValue(spatial_context, f)
        mapper.GetInputPort("edge_force").FixValue(mapper_context, f)
        mapper.GetInputPort("plant_state").FixValue(mapper_context, state)
        accelerations = []
        for applied_spatial in (True, False):
            context = plant.CreateDefaultContext()
            plant.SetPositionsAndVelocities(context, state)
            if applied_spatial:
                forces = spatial.GetOutputPort("spatial_force").Eval(spatial_context)
                plant.get_applied_spatial_force_input_port().FixValue(context, forces)
                plant.get_applied_generalized_force_input_port().FixValue(context, np.zeros(4))
            else:
                plant.get_applied_generalized_force_input_port().FixValue(
                    context, mapper.GetOutputPort("generalized_force").Eval(mapper_context))
            accelerations.append(plant.EvalTimeDerivatives(context).CopyToVector()[4:])
        np.testing.assert_allclose(accelerations[0], accelerations[1], rtol=1e-10, atol=1e-10)
