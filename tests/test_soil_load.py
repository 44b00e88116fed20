"""SoilCuttingLoad (dozer_drake.systems.soil) and its law (dozer_drake.model.cutting): depth below
the original ground, the force's components against hand values, and the joint torque it makes
through EdgeForceToGeneralized."""

import math

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.framework import DiagramBuilder

from dozer_drake.model.cutting import (
    STANDSTILL_BAND_M_S,
    cut_depth,
    cutting_force,
    ground_elevation,
)
from dozer_drake.parameters import SoilParams
from dozer_drake.scenario import GroundProfile, SoilLoad
from dozer_drake.systems.plant import (
    BladeEdgeSensor,
    EdgeForceToGeneralized,
    named_state,
    velocity_indices,
)
from dozer_drake.systems.soil import SoilCuttingLoad

SLOPED = SoilParams(vertical_n_per_m=1.5e5, horizontal_n_per_m=3.0e5)
SLOPED_GROUND = GroundProfile(at_m=[0.0, 10.0, 12.0], elevation_m=[0.0, -0.5, -0.5])

def test_defaults_give_the_paper_load_at_the_trench_depth():
    params = SoilLoad()
    assert not params.enabled
    f_x, f_z = cutting_force(params, 0.2, 1.0)
    assert f_z == pytest.approx(-20.0e3, rel=1e-12)  # the paper's 20 kN (Fig. 8)
    assert f_x == pytest.approx(-80.0e3 * math.tanh(1.0 / 0.05), rel=1e-12)
    assert f_x == pytest.approx(-80.0e3, rel=1e-12)  # tanh(20) = 1 to double precision


@pytest.mark.parametrize("x, z", [(4.0, -0.2), (4.0, 0.0), (4.0, 1.5), (-3.0, 0.0),
                                  (11.0, -0.5), (30.0, -0.45)])
def test_no_force_on_or_above_the_ground(x, z):
    depth = cut_depth(SLOPED_GROUND, x, z)
    assert depth == 0.0
    np.testing.assert_array_equal(cutting_force(SLOPED, depth, 1.0), [0.0, 0.0])


@pytest.mark.parametrize("x, z, ground, depth", [
    (4.0, -0.35, -0.2, 0.15),  # between knots: 0 + (4 / 10) (-0.5)
    (7.5, -0.5, -0.375, 0.125),
    (-3.0, -0.1, 0.0, 0.1),  # before the first knot: held
    (20.0, -0.6, -0.5, 0.1),  # after the last knot: held
])
def test_depth_below_the_original_ground_by_hand(x, z, ground, depth):
    assert ground_elevation(SLOPED_GROUND, x) == pytest.approx(ground, abs=1e-15)
    assert cut_depth(SLOPED_GROUND, x, z) == pytest.approx(depth, abs=1e-15)


def test_single_knot_is_a_level_ground():
    level = GroundProfile(at_m=[5.0], elevation_m=[-0.3])
    np.testing.assert_allclose(cut_depth(level, np.array([-50.0, 5.0, 50.0]), -0.4), 0.1,
                               atol=1e-15)


@pytest.mark.parametrize("depth", [1e-3, 0.01, 0.1, 0.25, 0.6])
def test_force_is_linear_in_depth(depth):
    speed = 0.8
    f_x, f_z = cutting_force(SLOPED, depth, speed)
    assert f_z == pytest.approx(-1.5e5 * depth, rel=1e-14)
    assert f_x == pytest.approx(-3.0e5 * depth * math.tanh(speed / 0.05), rel=1e-14)
    # Doubling the depth doubles both components.
    np.testing.assert_allclose(cutting_force(SLOPED, 2 * depth, speed), [2 * f_x, 2 * f_z],
                               rtol=1e-14)


def test_negative_depth_is_no_cut():
    np.testing.assert_array_equal(cutting_force(SLOPED, -0.1, 1.0), [0.0, 0.0])


def test_horizontal_force_resists_travel_and_vanishes_at_standstill():
    depth = 0.2
    f_forward = cutting_force(SLOPED, depth, 1.0)
    f_still = cutting_force(SLOPED, depth, 0.0)
    f_reverse = cutting_force(SLOPED, depth, -1.0)
    assert f_forward[0] < 0.0  # against forward travel
    assert f_still[0] == 0.0  # no sliding, no cutting resistance
    assert f_reverse[0] > 0.0 and f_reverse[0] == pytest.approx(-f_forward[0], rel=1e-15)
    # The vertical pull does not depend on the speed.
    assert f_forward[1] == f_still[1] == f_reverse[1] == pytest.approx(-3.0e4, rel=1e-14)
    # At the band's speed the resistance is tanh(1) = 76 % developed.
    assert STANDSTILL_BAND_M_S == 0.05
    assert cutting_force(SLOPED, depth, 0.05)[0] == pytest.approx(-6.0e4 * math.tanh(1.0),
                                                                  rel=1e-14)


def test_arrays_broadcast():
    depth = np.array([0.0, 0.1, 0.2])
    forces = cutting_force(SLOPED, depth, np.array([1.0, 0.0, 1.0]))
    assert forces.shape == (3, 2)
    np.testing.assert_allclose(forces[:, 1], -1.5e5 * depth, rtol=1e-14)
    np.testing.assert_allclose(forces[:, 0], [0.0, 0.0, -6.0e4 * math.tanh(20.0)], rtol=1e-14)


@pytest.mark.parametrize("changes, field_name", [
    ({"vertical_n_per_m": -1.0}, "SoilParams.vertical_n_per_m"),
    ({"horizontal_n_per_m": -1.0}, "SoilParams.horizontal_n_per_m"),
    ({"horizontal_n_per_m": math.inf}, "SoilParams.horizontal_n_per_m"),
    ({"vertical_n_per_m": math.nan}, "SoilParams.vertical_n_per_m"),
    ({"at_m": [0.0, 0.0], "elevation_m": [0.0, 0.0]}, "GroundProfile.at_m"),
    ({"at_m": [1.0, 0.0], "elevation_m": [0.0, 0.0]}, "GroundProfile.at_m"),
    ({"at_m": [], "elevation_m": []}, "GroundProfile.at_m"),
    ({"at_m": [0.0, math.nan], "elevation_m": [0.0, 0.0]}, "GroundProfile.at_m"),
    ({"at_m": [0.0, 1.0], "elevation_m": [0.0]}, "GroundProfile.elevation_m"),
    ({"at_m": [0.0, 1.0], "elevation_m": [0.0, math.inf]}, "GroundProfile.elevation_m"),
])
def test_invalid_params_name_the_field(changes, field_name):
    schema = SoilParams if field_name.startswith("SoilParams") else GroundProfile
    with pytest.raises(ValueError, match=field_name.replace(".", r"\.")):
        schema(**changes)


def test_params_load_from_yaml():
    params = yaml_load_typed(schema=SoilLoad, data="enabled: true\nvertical_n_per_m: 2.0e5\n")
    assert params.enabled and params.vertical_n_per_m == 2.0e5
    assert params.horizontal_n_per_m == SoilParams().horizontal_n_per_m
    with pytest.raises(RuntimeError, match="bogus"):
        yaml_load_typed(schema=SoilLoad, data="bogus: 1\n")


@pytest.mark.parametrize("edge, body_velocity", [
    ([4.0, -0.35], [1.0, 0.0, 0.0]),
    ([7.5, -0.6], [0.02, -0.1, 0.05]),
    ([7.5, -0.6], [0.0, 0.3, 0.0]),
    ([-1.0, 0.2], [1.0, 0.0, 0.0]),
    ([11.0, -0.8], [-0.7, 0.0, -0.1]),
])
def test_system_output_equals_the_law(edge, body_velocity):
    system = SoilCuttingLoad(SLOPED, SLOPED_GROUND)
    context = system.CreateDefaultContext()
    system.GetInputPort("edge_position").FixValue(context, edge)
    system.GetInputPort("body_velocity").FixValue(context, body_velocity)
    depth = cut_depth(SLOPED_GROUND, *edge)
    np.testing.assert_array_equal(system.GetOutputPort("edge_force").Eval(context),
                                  cutting_force(SLOPED, depth, body_velocity[0]))
    assert system.GetOutputPort("cut_depth").Eval(context)[0] == depth


def test_joint_torque_is_the_moment_of_the_cutting_force(plant):
    """BladeEdgeSensor -> SoilCuttingLoad -> EdgeForceToGeneralized: the joint-1 torque equals
    (r x F) . axis, with r from joint 1 to the edge and the axis taken from the plant."""
    builder = DiagramBuilder()
    sensor = builder.AddSystem(BladeEdgeSensor(plant))
    soil = builder.AddSystem(SoilCuttingLoad(SLOPED, SLOPED_GROUND))
    to_generalized = builder.AddSystem(EdgeForceToGeneralized(plant))
    builder.ExportInput(to_generalized.GetInputPort("plant_state"), "plant_state")
    builder.ExportInput(sensor.GetInputPort("body_poses"), "body_poses")
    builder.ExportInput(soil.GetInputPort("body_velocity"), "body_velocity")
    builder.Connect(sensor.GetOutputPort("edge_position"), soil.GetInputPort("edge_position"))
    builder.Connect(soil.GetOutputPort("edge_force"), to_generalized.GetInputPort("edge_force"))
    builder.ExportOutput(to_generalized.GetOutputPort("generalized_force"), "generalized_force")
    builder.ExportOutput(soil.GetOutputPort("edge_force"), "edge_force")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.CreateDefaultContext()
    _, arm_v = velocity_indices(plant)
    joint = plant.GetJointByName("joint1")
    edge_frame = plant.GetFrameByName("blade_edge")
    # Body poses and joint angles that put the edge 0.05-0.4 m into the sloped ground.
    states = [([1.0, -0.1, 0.0, -0.15], 1.0), ([4.0, -0.2, -0.05, -0.08], 0.6),
              ([6.0, -0.3, 0.06, -0.15], 1.2), ([8.0, -0.35, -0.1, -0.05], -0.5)]
    for q, speed in states:
        state = named_state(plant, q, [speed, 0.0, 0.0, 0.0])
        diagram.get_input_port(0).FixValue(context, state)
        diagram.GetInputPort("body_velocity").FixValue(context, [speed, 0.0, 0.0])
        plant.SetPositionsAndVelocities(plant_context, state)
        diagram.GetInputPort("body_poses").FixValue(
            context, plant.get_body_poses_output_port().Eval(plant_context))
        edge = edge_frame.CalcPoseInWorld(plant_context).translation()
        pivot = joint.frame_on_child().CalcPoseInWorld(plant_context)
        axis = pivot.rotation() @ joint.revolute_axis()
        depth = cut_depth(SLOPED_GROUND, edge[0], edge[2])
        assert 0.05 < depth < 0.4
        f_x, f_z = -3.0e5 * depth * math.tanh(speed / 0.05), -1.5e5 * depth  # by hand
        np.testing.assert_allclose(diagram.GetOutputPort("edge_force").Eval(context),
                                   [f_x, f_z], rtol=1e-12)
        r = edge - pivot.translation()
        moment = np.cross(r, [f_x, 0.0, f_z]) @ axis
        generalized = diagram.GetOutputPort("generalized_force").Eval(context)
        assert generalized[arm_v] == pytest.approx(moment, rel=1e-10)
        # The planar form: the joint axis is -y, so the moment is r_x f_z - r_z f_x.
        assert moment == pytest.approx(r[0] * f_z - r[2] * f_x, rel=1e-12)


def test_the_diagrams_soil_cuts_below_the_scenarios_one_ground():
    """The soil load of a scenario measures the depth below its `ground` (the same ground as
    the terrain's): on a ground raised to 0.5 m, the edge at its initial height is that much
    deeper than on the level ground."""
    from dozer_drake.build.diagram import build_diagram, find_system, set_initial_state
    from dozer_drake.build.scenario_physics import initial_conditions
    from dozer_drake.loading import load_scenario

    depths = []
    for elevation in (0.0, 0.5):
        scenario = load_scenario("trench_soil", overrides={"ground.elevation_m": [elevation]})
        diagram = build_diagram(scenario)
        context = diagram.CreateDefaultContext()
        set_initial_state(diagram, context, scenario)
        soil = find_system(diagram, "machine/edge_load")
        depth = soil.GetOutputPort("cut_depth").Eval(soil.GetMyContextFromRoot(context))[0]
        edge_z = initial_conditions(scenario).edge_position[1]
        assert depth == pytest.approx(max(elevation - edge_z, 0.0), abs=1e-12)
        depths.append(depth)
    assert depths[1] > depths[0] + 0.45
