"""The full system diagram (dozer_drake.build.diagram: the machine and the controller wired port
by port), its simulation and the scenario YAML."""

import math

import numpy as np
import pytest

from dozer_drake.build.diagram import LOGGED_OUTPUTS, build_diagram, find_system
from dozer_drake.build.machine import edge_load_trajectory
from dozer_drake.build.scenario_physics import check_physics
from dozer_drake.loading import load_scenario
from dozer_drake.model import physics
from dozer_drake.parameters import MachineParams
from dozer_drake.scenario import BodyMotion, EdgeLoad, Scenario, TestLaw, dump_scenario
from dozer_drake.simulation import simulate

MACHINE_SUBSYSTEMS = ("body_motion", "body_driver", "valve", "hydraulics", "plant", "scene_graph",
                      "edge_sensor", "edge_load", "edge_force_to_generalized", "joint_state",
                      "body_pose")
TEST_LAW_SUBSYSTEMS = ("test_law", "joint_reference")


def _holding_scenario(theta0, body_motion=None, **kwargs):
    return Scenario(name="hold", controller="test_law", duration_s=3.0, initial_theta1_rad=theta0,
                    body_motion=body_motion or BodyMotion(),
                    test_law=TestLaw(times_s=[0.0], theta1_rad=[theta0]), **kwargs)


@pytest.mark.parametrize("theta0, motion", [
    (0.05, None),
    (-0.1, BodyMotion(times_s=[0.0], x_m=[2.0], z_m=[0.3], pitch_rad=[0.12])),
])
def test_static_equilibrium_holds(theta0, motion):
    scenario = _holding_scenario(theta0, motion)
    result = simulate(scenario)
    logs = result.logs
    assert logs["time"][-1] == pytest.approx(3.0)
    # Bound: the joint drifts less than 1e-6 rad and the pressures move less than 1 kPa over
    # 3 s. The initial pressures balance gravity exactly, friction is zero at rest and the
    # valve stays closed, so any drift would be a modelling or wiring error. The joint rate
    # is bounded by RK3's error control, not by zero: the friction's stiff mode at rest (about
    # -700 1/s) is beyond RK3's stability at the 10 ms step cap, so a disturbance of rounding
    # size (1e-17 rad/s here: the body drives' gravity compensation and the compiled kernels
    # round differently from the MultibodyPlant) grows until the error control holds it, at
    # about 1e-5 rad/s; only a plant balanced to the last bit stays at exactly zero.
    assert np.max(np.abs(logs["joint_state"][:, 0] - theta0)) < 1e-6
    assert np.max(np.abs(logs["joint_state"][:, 1])) < 3e-5
    pitch = scenario.body_motion.pitch_rad[0]
    params = scenario.plant
    p_a0, p_b0 = physics.holding_pressures(params.arm, params.cylinder, theta0, 1.0e6, pitch)
    np.testing.assert_allclose(logs["pressures"][0], [p_a0, p_b0], rtol=1e-12)
    assert np.max(np.abs(logs["pressures"] - [p_a0, p_b0])) < 1e3
    # The command stays inside the valve's deadband (all paths closed).
    deadband = min(params.valve.table_at.deadband(), params.valve.table_bt.deadband())
    assert np.max(np.abs(logs["command"])) < deadband
    assert np.max(np.abs(logs["spool"][:, 0])) < deadband
    # The body stayed where it was put.
    np.testing.assert_allclose(logs["body_pose"], np.tile(
        [scenario.body_motion.x_m[0], scenario.body_motion.z_m[0], pitch],
        (len(logs["time"]), 1)), atol=1e-9)


def test_edge_load_deflects_the_oil_spring():
    """A 20 kN downward edge load with the valve closed deflects the joint by tau / k, with k the
    hydraulic stiffness. p_a starts at 5 MPa so no chamber reaches the make-up valve."""
    theta0, force = 0.05, 2.0e4
    scenario = _holding_scenario(theta0, initial_pressure_a_pa=5.0e6,
                                 edge_load=EdgeLoad(downward_force_n=force, start_s=0.2,
                                                    ramp_s=0.3))
    result = simulate(scenario)
    params = scenario.plant
    logs = result.logs
    assert np.max(np.abs(logs["spool"][:, 0])) < 0.1  # the valve never opened
    lever = 3.35 * math.cos(theta0) + 0.62 * math.sin(theta0)  # edge ahead of joint 1, by hand
    k = physics.hydraulic_stiffness(params.arm, params.cylinder, theta0)
    final = logs["joint_state"][-20:, 0].mean() - theta0
    # Linear spring; the neglected terms (moment-arm and volume changes, regularised friction
    # at rest) are below 1e-3 relative for a 3e-4 rad deflection.
    assert final == pytest.approx(-force * lever / k, rel=2e-3)
    # Before the load starts nothing moves.
    before = logs["time"] < 0.2
    assert np.max(np.abs(logs["joint_state"][before, 0] - theta0)) < 1e-9


def test_edge_load_trajectory_values():
    load = EdgeLoad(downward_force_n=2.0e4, start_s=1.0, ramp_s=0.5)
    trajectory = edge_load_trajectory(load, 3.0)
    for t, f in ((0.0, 0.0), (0.9, 0.0), (1.25, -1.0e4), (1.5, -2.0e4), (3.0, -2.0e4)):
        np.testing.assert_allclose(trajectory.value(t).ravel(), [0.0, f], atol=1e-6)


def test_graphviz_shows_the_two_halves_and_their_subsystems_one_level_down():
    diagram = build_diagram(_holding_scenario(0.0))
    top = diagram.GetGraphvizString(max_depth=1)
    assert "name=machine\n" in top and "name=controller\n" in top
    for log_name in LOGGED_OUTPUTS:
        assert f"name=log_{log_name}\n" in top
    inside = diagram.GetGraphvizString(max_depth=2)
    for name in MACHINE_SUBSYSTEMS + TEST_LAW_SUBSYSTEMS:
        assert f"name={name}\n" not in top, name  # at depth 1 the halves are closed boxes
        assert f"name={name}\n" in inside, name


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pydot's use of old pyparsing names
def test_graphviz_renders_to_svg():
    pydot = pytest.importorskip("pydot")
    import shutil

    if shutil.which("dot") is None:
        pytest.skip("graphviz 'dot' is not installed")
    diagram = build_diagram(_holding_scenario(0.0))
    graphs = pydot.graph_from_dot_data(diagram.GetGraphvizString(max_depth=2))
    svg = graphs[0].create_svg().decode()
    assert "<svg" in svg and "hydraulics" in svg and "body_driver" in svg


def test_loggers_exist_with_expected_sizes():
    diagram = build_diagram(_holding_scenario(0.0))
    sizes = {"joint_state": 2, "pressures": 2, "spool": 2, "command": 1, "body_pose": 3,
             "edge_position": 2, "piston": 2, "joint_reference": 2}
    for name, size in sizes.items():
        logger = find_system(diagram, f"log_{name}")
        assert logger.get_input_port().size() == size


def test_simulation_logs_are_consistent():
    scenario = Scenario(name="short", controller="test_law", duration_s=1.0, initial_theta1_rad=0.1,
                        test_law=TestLaw(times_s=[0.0], theta1_rad=[0.1]))
    logs = simulate(scenario).logs
    n = len(logs["time"])
    np.testing.assert_allclose(logs["time"], np.arange(n) * 0.01, atol=1e-9)
    assert n == 101
    for name in LOGGED_OUTPUTS:
        assert logs[name].shape[0] == n
    # The piston log is eq. (3) of the joint log; the edge log is the hand kinematics.
    theta = logs["joint_state"][:, 0]
    params = scenario.plant
    np.testing.assert_allclose(logs["piston"][:, 0],
                               physics.piston_position(params.arm, params.cylinder, theta),
                               atol=1e-12)
    edge_x = -0.20 + 3.35 * np.cos(theta) + 0.62 * np.sin(theta)
    edge_z = 0.65 + 3.35 * np.sin(theta) - 0.62 * np.cos(theta)
    np.testing.assert_allclose(logs["edge_position"], np.column_stack([edge_x, edge_z]),
                               atol=1e-9)
    np.testing.assert_allclose(logs["joint_reference"][:, 0], 0.1, atol=0)


BOUNDARY_CASES = {
    "nmpc": ("trench", {}),
    "nmpc_sensed_terrain": ("trench_terrain", {
        "sensors.enabled": True, "delays.measurement_s": 0.01, "delays.valve_dead_time_s": 0.02,
        "delays.compensate": True, "estimator.enabled": True, "nmpc.previewer.kind": "terrain"}),
    "test_law_sensed": ("plant_stationary", {"sensors.enabled": True}),
}


@pytest.mark.parametrize("case", BOUNDARY_CASES)
def test_the_root_connects_exactly_the_boundary(case):
    """Between the two halves: each controller input from the machine output of its name (a
    sensor-side one, never a truth signal) with its sample's stamp, the valve command (with
    its stamp and reference) back; everything else at the root is a logger reading an
    exported port (without faults: no injector), and the root exports nothing."""
    from pydrake.systems.primitives import VectorLogSink

    from dozer_drake.build.machine import COMMAND_INPUTS

    name, overrides = BOUNDARY_CASES[case]
    diagram = build_diagram(load_scenario(name, overrides=overrides))
    machine, controller = find_system(diagram, "machine"), find_system(diagram, "controller")
    halves = {"machine", "controller"}
    crossing, logged = set(), 0
    for (sink, i), (source, j) in diagram.connection_map().items():
        if isinstance(sink, VectorLogSink):
            assert source.get_name() in halves
            logged += 1
            continue
        crossing.add((source.get_name(), source.get_output_port(j).get_name(),
                      sink.get_name(), sink.get_input_port(i).get_name()))
    inputs = [controller.get_input_port(i).get_name()
              for i in range(controller.num_input_ports())]
    # Each checked input's stamp (<name>_stamp) from the root's SampleStamp: what its LCM
    # message would carry.
    signals = [n for n in inputs if not n.endswith("_stamp")]
    assert crossing == {("machine", n, "controller", n) for n in signals} | {
        ("controller", n, "machine", n) for n in COMMAND_INPUTS} | {
        ("sample_stamp", "stamp", "controller", n) for n in inputs if n.endswith("_stamp")}
    assert not [n for n in inputs if n.startswith("true_")]
    # The valve command with its stamp and reference, fed above.
    assert [machine.get_input_port(i).get_name()
            for i in range(machine.num_input_ports())] == list(COMMAND_INPUTS)
    others = [s for s in diagram.GetSystems()
              if s.get_name() not in halves | {"sample_stamp"}]
    assert all(isinstance(s, VectorLogSink) for s in others) and len(others) == logged
    assert diagram.num_input_ports() == 0 and diagram.num_output_ports() == 0


def test_find_system_follows_a_path_and_names_what_is_there_when_it_finds_nothing():
    from dozer_drake.systems.hydraulics import CylinderHydraulics
    from dozer_drake.systems.test_law import JointPdValveLaw

    diagram = build_diagram(_holding_scenario(0.0))
    assert isinstance(find_system(diagram, "machine/hydraulics"), CylinderHydraulics)
    assert isinstance(find_system(diagram, "controller/test_law"), JointPdValveLaw)
    assert find_system(diagram, "machine") is not find_system(diagram, "controller")
    assert find_system(diagram, "log_edge_position").get_name() == "log_edge_position"
    # A wrong name: the path, where the lookup stopped, and what is there.
    with pytest.raises(LookupError, match=r"no system 'machine/hydraulix': 'machine' has no "
                                          r"subsystem 'hydraulix'; its subsystems: .*"
                                          r"\bhydraulics\b"):
        find_system(diagram, "machine/hydraulix")
    with pytest.raises(LookupError, match=r"the diagram 'dozer_hold' has no subsystem "
                                          r"'hydraulics'; its subsystems: controller, log_"):
        find_system(diagram, "hydraulics")  # it is the machine's, not the root's
    with pytest.raises(LookupError, match=r"'machine/hydraulics' is a CylinderHydraulics, not "
                                          r"a diagram, so it has no subsystem 'pressures'"):
        find_system(diagram, "machine/hydraulics/pressures")


def test_plant_arm_override_acts_on_the_multibody_plant():
    """plant.arm's mass, centre of mass and inertia reach the MultibodyPlant (as its Context's
    parameters, set with the initial state): its mass matrix and gravity force at joint 1 are
    eq. (1)'s with the overridden values, and the controller's model follows the plant."""
    from dozer_drake.build.diagram import set_initial_state
    from dozer_drake.parameters import ArmParams
    from dozer_drake.systems.plant import named_state, velocity_indices

    arm = ArmParams(mass_kg=3500.0, com_distance_m=2.9, inertia_about_joint_kg_m2=31500.0)
    scenario = Scenario(controller="nmpc", plant=MachineParams(arm=arm))
    diagram = build_diagram(scenario)
    plant = find_system(diagram, "machine/plant")
    root = diagram.CreateDefaultContext()
    set_initial_state(diagram, root, scenario)
    context = plant.GetMyMutableContextFromRoot(root)
    _, arm_v = velocity_indices(plant)
    theta = 0.1
    plant.SetPositionsAndVelocities(context, named_state(plant, [0, 0, 0, theta], np.zeros(4)))
    assert plant.CalcMassMatrix(context)[arm_v, arm_v] == pytest.approx(31500.0, rel=1e-12)
    assert plant.CalcGravityGeneralizedForces(context)[arm_v] == pytest.approx(
        -3500.0 * 9.81 * 2.9 * np.cos(theta), rel=1e-3)
    assert find_system(diagram, "controller/nmpc").model.params.arm == arm


# --- Scenario YAML -------------------------------------------------------------------------


def test_scenario_yaml_round_trip():
    scenario = Scenario(
        name="round_trip", controller="test_law", duration_s=2.5, initial_theta1_rad=0.12, initial_pressure_a_pa=2.0e6,
        body_motion=BodyMotion(times_s=[0.0, 1.0, 2.0], x_m=[0.0, 0.5, 1.0],
                               z_m=[0.0, 0.1, 0.0], pitch_rad=[0.0, 0.05, -0.02], speed_m_s=0.7),
        edge_load=EdgeLoad(downward_force_n=2.0e4, start_s=0.5, ramp_s=0.2),
        test_law=TestLaw(times_s=[0.0, 1.0], theta1_rad=[0.12, 0.0], kp_per_rad=10.0,
                         kd_s_per_rad=0.5),
        log_period_s=0.02)
    scenario.simulator.accuracy = 1e-5
    text = dump_scenario(scenario)
    loaded = load_scenario(data=text)
    assert dump_scenario(loaded) == text
    for name in ("name", "duration_s", "initial_theta1_rad", "initial_pressure_a_pa",
                 "body_motion", "edge_load", "test_law", "plant", "log_period_s"):
        assert getattr(loaded, name) == getattr(scenario, name), name
    assert loaded.simulator.accuracy == 1e-5
    assert loaded.simulator.integration_scheme == "runge_kutta3"


def test_scenario_yaml_file_round_trip(tmp_path):
    scenario = Scenario(name="file", duration_s=1.5)
    path = tmp_path / "scenario.yaml"
    path.write_text(dump_scenario(scenario))
    loaded = load_scenario(path)
    assert loaded.name == "file" and loaded.duration_s == 1.5
    assert loaded.plant == MachineParams()


def test_partial_yaml_keeps_defaults_and_overrides_nested_fields():
    loaded = load_scenario(data="name: partial\nplant:\n  cylinder:\n    bore_m: 0.12\n")
    assert loaded.plant.cylinder.bore_m == 0.12
    assert loaded.plant.cylinder.rod_m == 0.070
    assert loaded.duration_s == Scenario().duration_s


@pytest.mark.parametrize("text", ["duration_s: 1.0\nbogus: 3\n",
                                  "plant:\n  arm:\n    mass_kgs: 3000\n"])
def test_unknown_yaml_key_raises(text):
    with pytest.raises(Exception, match=r"bogus|mass_kgs"):
        load_scenario(data=text)


def test_initial_pressure_whose_hold_exceeds_relief_is_refused():
    params = MachineParams()
    _, p_b = physics.holding_pressures(params.arm, params.cylinder, 0.05, 15.0e6)
    assert p_b > params.cylinder.relief_pressure_pa  # by eq. (11) with the hand areas: 28.6 MPa
    scenario = Scenario(initial_theta1_rad=0.05, initial_pressure_a_pa=15.0e6)  # schema: valid
    with pytest.raises(ValueError, match=r"Scenario\.initial_pressure_a_pa"):
        check_physics(scenario)
    with pytest.raises(ValueError, match=r"Scenario\.initial_pressure_a_pa"):
        build_diagram(scenario)  # the factory checks a scenario that was never loaded


def test_negative_duration_raises_naming_the_field():
    with pytest.raises(ValueError, match=r"Scenario\.duration_s"):
        Scenario(duration_s=-1.0)
    with pytest.raises(ValueError, match=r"Scenario\.duration_s"):
        load_scenario(data="duration_s: -1.0\n")


def test_loaded_values_are_validated():
    with pytest.raises(ValueError, match=r"CylinderParams\.stroke_m"):
        load_scenario(data="plant:\n  cylinder:\n    stroke_m: 0.5\n")
    with pytest.raises(ValueError, match=r"BodyMotion\.pitch_rad"):
        load_scenario(data="body_motion:\n  pitch_rad: [0.7]\n")
    with pytest.raises(ValueError, match=r"Scenario\.initial_theta1_rad"):
        load_scenario(data="initial_theta1_rad: 0.5\n")  # beyond full retraction (0.32 rad)
    with pytest.raises(ValueError, match=r"BodyMotion\.z_m"):
        load_scenario(data="body_motion:\n  times_s: [0.0, 1.0]\n  x_m: [0, 0]\n"
                           "  z_m: [0]\n  pitch_rad: [0, 0]\n")
