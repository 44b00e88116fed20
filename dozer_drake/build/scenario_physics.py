"""What a scenario's fields imply once physics enters, for the diagram and for the checks that
need it (`dozer_drake.scenario` keeps the schema and the checks that need none):

- `initial_conditions`: the state a run starts from (the body at t = 0, joint 1 by inverse
  kinematics on the reference with start_on_reference);
- `controller_params`: the controller's machine parameters, `model` (or `plant`) with
  `model_error` applied (`apply_model_error`);
- `desired_elevation`, `original_ground`, `body_path`: the reference, the ground and the body's
  prescribed path as the functions and grids the systems read;
- `check_physics`: every check that needs them (the initial angle inside the stroke's joint
  range, the reach of every desired elevation, the holding pressures, a model_error that
  applies, a stroke that covers the working range), each error naming the field and the
  accepted range. `dozer_drake.loading` runs it on every scenario it loads, and
  `build.diagram.build_diagram` on every scenario it builds.

Pure functions of the scenario: nothing here changes it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from dozer_drake.model.ground import GroundGrid, grid_ground, track_pose
from dozer_drake.model.kinematics import edge_in_world, joint_angle_for_edge_elevation
from dozer_drake.model.motion import PrescribedBodyPath, body_pose_trajectory
from dozer_drake.model.physics import cylinder_length, holding_pressures, joint_range
from dozer_drake.overrides import field_type
from dozer_drake.parameters import MachineParams, _require
from dozer_drake.reference import DesiredElevation
from dozer_drake.scenario import BodyMotion, Reference, Scenario, validate_tree


@dataclass(frozen=True)
class InitialConditions:
    """What a scenario's run starts from at t = 0, derived from its fields by
    `initial_conditions`: the checks check it, the diagram is initialised from it."""

    body_pose: np.ndarray
    """[x (m), z (m), pitch (rad)] of the body frame in the world."""
    body_velocity: np.ndarray
    """[x_dot (m/s), z_dot (m/s), pitch_dot (rad/s)]."""
    theta1_rad: float
    """Joint 1's angle (at rest)."""
    edge_position: np.ndarray
    """[x, z] of the blade edge in the world (m)."""


def desired_elevation(reference: Reference) -> DesiredElevation:
    """The desired elevation as a function of t or of the edge's world x."""
    return DesiredElevation(reference.domain, reference.at, reference.elevation_m)


def body_path(body_motion: BodyMotion) -> PrescribedBodyPath:
    """The knots' pose over time (the knot spline plus speed_m_s t on x)."""
    return PrescribedBodyPath(body_pose_trajectory(body_motion.times_s, body_motion.x_m,
                                                   body_motion.z_m, body_motion.pitch_rad),
                              body_motion.speed_m_s)


def original_ground(scenario: Scenario) -> tuple[GroundGrid, np.ndarray]:
    """The terrain's ground grid and the original (uncut) ground's heights on it (m)."""
    ground = scenario.ground
    grid = GroundGrid.spanning(ground.grid_start_m, ground.grid_end_m, ground.grid_step_m)
    return grid, np.interp(grid.x, ground.at_m, ground.elevation_m)


def controller_params(scenario: Scenario) -> MachineParams:
    """The controller's machine parameters (NMPC, previewer, load observer): `model` (or,
    unset, `plant`) with `model_error` applied."""
    base = scenario.model if scenario.model is not None else scenario.plant
    return apply_model_error(base, scenario.model_error) if scenario.model_error else base


def command_plan_length(scenario: Scenario) -> int:
    """How many commands a valve command message carries (`systems.command_stamp`): the
    NMPC's control horizon Nc (its plan from the sample on), or 1 for the test law (a law
    without a plan sends its command alone)."""
    return scenario.nmpc.problem.control_horizon if scenario.controller == "nmpc" else 1


def initial_conditions(scenario: Scenario) -> InitialConditions:
    """The state the run starts from at t = 0, derived from the fields (none is changed).

    The body: on the knots' spline at t = 0, or with the terrain enabled resting on the
    original ground at x_m[0], driving at speed_m_s. Joint 1: initial_theta1_rad, or with
    start_on_reference (NMPC) the angle that puts the edge on its reference.
    """
    motion, arm = scenario.body_motion, scenario.plant.arm
    if motion.terrain.enabled:
        grid, heights = original_ground(scenario)
        z, pitch = track_pose(grid_ground(grid, heights), motion.x_m[0],
                              scenario.plant.undercarriage.track_length_m)
        pose = np.array([motion.x_m[0], float(z), float(pitch)])
        velocity = np.array([motion.speed_m_s, 0.0, 0.0])
    else:
        path = body_path(motion)
        pose, velocity = path.evaluate(0.0, 0), path.evaluate(0.0, 1)
    theta = scenario.initial_theta1_rad
    if scenario.starts_on_reference():
        desired = desired_elevation(scenario.reference)
        for _ in range(5):  # the edge's world x depends on theta1 (space domain)
            edge_x = edge_in_world(arm, pose, theta)[0]
            theta = float(joint_angle_for_edge_elevation(
                arm, pose, desired.at_edge(0.0, edge_x)[0])[0])
    return InitialConditions(pose, velocity, theta, edge_in_world(arm, pose, theta))


def check_machine(params: MachineParams, where: str = "plant") -> None:
    """The lift geometry's stroke must cover ArmParams.working_range_rad (the cylinder is
    longest at the lowest angle); the error names the field of `where` (plant or model)."""
    a, c = params.arm, params.cylinder
    lo, hi = a.working_range_rad
    need_short, need_long = cylinder_length(a, hi), cylinder_length(a, lo)
    _require(c.closed_length_m <= need_short and need_long <= c.closed_length_m + c.stroke_m,
             f"{where}.cylinder.stroke_m (CylinderParams.stroke_m)",
             f"a stroke that reaches ArmParams.working_range_rad = {a.working_range_rad}: "
             f"the cylinder must span [{need_short:.3f}, {need_long:.3f}] m, it spans "
             f"[{c.closed_length_m:.3f}, {c.closed_length_m + c.stroke_m:.3f}] m",
             c.stroke_m)


def check_physics(scenario: Scenario) -> Scenario:
    """Raises ValueError (one line, naming the field and the accepted range) for a scenario
    whose fields each validate but whose physics cannot start or cannot track: see the module
    docstring. Returns the scenario."""
    plant = scenario.plant
    check_machine(plant, "plant")
    model = controller_params(scenario)  # raises on a bad model_error
    if model is not plant:
        check_machine(model, "model")
    lo, hi = joint_range(plant.arm, plant.cylinder)
    if scenario.controller == "nmpc":
        _check_reach(scenario, lo, hi)
    initial = initial_conditions(scenario)
    angle = ("Scenario.start_on_reference (the angle on the reference)"
             if scenario.starts_on_reference() else "Scenario.initial_theta1_rad")
    _require(lo < initial.theta1_rad < hi, angle,
             f"an angle inside the stroke's joint range ({lo:.4f}, {hi:.4f}) rad",
             initial.theta1_rad)
    cyl, p_a = plant.cylinder, scenario.initial_pressure_a_pa
    _require(cyl.return_pressure_pa <= p_a < cyl.supply_pressure_pa,
             "Scenario.initial_pressure_a_pa",
             f"a pressure in [{cyl.return_pressure_pa}, {cyl.supply_pressure_pa}) Pa", p_a)
    _, p_b = holding_pressures(plant.arm, cyl, initial.theta1_rad, p_a, initial.body_pose[2])
    _require(cyl.return_pressure_pa <= p_b < cyl.relief_pressure_pa,
             "Scenario.initial_pressure_a_pa",
             "a pressure whose holding rod-side pressure lies in [return_pressure_pa, "
             f"relief_pressure_pa) (it needs p_b = {p_b:.4g} Pa)", p_a)
    return scenario


def _check_reach(scenario: Scenario, lo: float, hi: float) -> None:
    """Every desired elevation must be reachable within the stroke from the body's heights
    and pitches over the run (checked at each body-motion extreme)."""
    motion, reference = scenario.body_motion, scenario.reference
    poses = np.array([[0.0, z, p] for z in (min(motion.z_m), max(motion.z_m))
                      for p in (min(motion.pitch_rad), max(motion.pitch_rad))])
    for elevation in reference.elevation_m:
        theta, ok = joint_angle_for_edge_elevation(scenario.plant.arm, poses, elevation)
        _require(bool(np.all(ok) and np.all((theta > lo) & (theta < hi))),
                 "Reference.elevation_m",
                 f"elevations the blade can reach: joint angles inside ({lo:.4f}, {hi:.4f}) "
                 f"rad for every body pose of the run, but {elevation} m needs "
                 f"{np.round(theta, 4).tolist()} rad", reference.elevation_m)


def apply_model_error(params: MachineParams, factors: dict[str, float]) -> MachineParams:
    """A copy of `params` with each numeric field at a dotted path ("arm.mass_kg") multiplied
    by its factor. "valve.deadband" scales the overlap (leading closed travel) of every
    opening table. An unknown path or a factor outside (0, 10] raises naming it."""
    for path, factor in factors.items():
        _require(isinstance(factor, (int, float)) and math.isfinite(factor)
                 and 0 < factor <= 10, f"Scenario.model_error[{path!r}]",
                 "a relative factor in (0, 10]", factor)
        if path == "valve.deadband":
            params = _scaled_deadband(params, factor)
            continue
        try:
            kind = field_type(MachineParams, path)
        except ValueError as error:
            raise ValueError(f"Scenario.model_error: {error}") from error
        _require(kind is float, f"Scenario.model_error[{path!r}]",
                 "the path of a numeric (float) field of MachineParams, or valve.deadband", kind)
        if path in ("arm.mass_kg", "arm.com_distance_m"):
            params = dataclasses.replace(params, arm=_scaled_arm(params.arm, path[4:], factor))
        else:
            params = _replaced(params, path.split("."), factor)
    return validate_tree(params)


def _scaled_arm(arm, name: str, factor: float):
    """The arm with its mass or centre-of-mass distance scaled, the inertia about the joint
    following by the parallel-axis theorem (the inertia about the centre of mass scales with
    the mass: the same shape, denser)."""
    m, d = arm.mass_kg, arm.com_distance_m
    own = arm.inertia_about_joint_kg_m2 - m * d**2
    if name == "mass_kg":
        m, own = m * factor, own * factor
    else:
        d = d * factor
    return dataclasses.replace(arm, mass_kg=m, com_distance_m=d,
                               inertia_about_joint_kg_m2=own + m * d**2)


def _replaced(obj, keys: list[str], factor: float):
    value = getattr(obj, keys[0])
    new = value * factor if len(keys) == 1 else _replaced(value, keys[1:], factor)
    return dataclasses.replace(obj, **{keys[0]: new})


def _scaled_deadband(params: MachineParams, factor: float) -> MachineParams:
    valve = params.valve
    tables = {}
    for name in ("table_pa", "table_pb", "table_at", "table_bt"):
        table = getattr(valve, name)
        band = table.deadband()
        tables[name] = dataclasses.replace(table, spool_position=[
            x * factor if x <= band else x for x in table.spool_position])
    return dataclasses.replace(params, valve=dataclasses.replace(valve, **tables))
