"""The dozer MultibodyPlant and the small systems that connect it to hydraulics and loads.

The body's motion is prescribed by the scenario while the arm is simulated dynamically: the body
joints (prismatic x, prismatic z, revolute pitch) are driven by actuators of a very large
reflected inertia commanded to the prescribed accelerations (`body_drive`), so the body follows
them whatever acts on it and the body's inertial coupling reaches the arm through the plant's
own (C++) dynamics. A continuous plant was chosen over a discrete SAP plant with stiff PD
actuators: it follows the prescribed motion to integrator accuracy with no one-step lag, and
needs no contact solver (the model has no contact). The edge load enters as an applied spatial
force (`EdgeForceOnBlade`), so the plant's derivatives need no Python call of their own.
"""

from __future__ import annotations

from importlib import resources

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.parsing import Parser
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (AddMultibodyPlantSceneGraph, ExternallyAppliedSpatialForce,
                                     MultibodyPlant)
from pydrake.multibody.tree import JacobianWrtVariable, RotationalInertia, SpatialInertia
from pydrake.systems.framework import (BasicVector, Diagram, DiagramBuilder, LeafSystem,
                                       ValueProducer)
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.primitives import Adder, MatrixGain

from dozer_drake.parameters import ArmParams
from dozer_drake.errors import ConfigurationError

BODY_JOINTS = ("body_x", "body_z", "body_pitch")
ARM_JOINT = "joint1"
EDGE_FRAME = "blade_edge"
ARM_BODY = "blade_arm"


def default_model_file() -> str:
    return str(resources.files("dozer_drake") / "models" / "dozer.sdf")


def set_arm_mass_properties(plant: MultibodyPlant, context, arm: ArmParams) -> None:
    """The arm body's mass, centre of mass (at com_distance_m on the arm frame's x axis) and
    pitch inertia about joint 1 from `arm`, set as the plant Context's parameters
    (`RigidBody.SetSpatialInertiaInBodyFrame`): the model file is used as it is, and one
    plant serves any ArmParams. The inertia about the centre of mass is J_b - m d^2
    (parallel-axis theorem); the other moments and the products stay the file's."""
    body = plant.GetRigidBodyByName(ARM_BODY)
    file_inertia = body.default_spatial_inertia()
    file_com = file_inertia.get_com()
    central = file_inertia.Shift(file_com).CalcRotationalInertia()
    (i_xx, _, i_zz), (i_xy, i_xz, i_yz) = central.get_moments(), central.get_products()
    i_yy = arm.inertia_about_joint_kg_m2 - arm.mass_kg * arm.com_distance_m**2
    com = np.array([arm.com_distance_m, file_com[1], file_com[2]])
    body.SetSpatialInertiaInBodyFrame(context, SpatialInertia.MakeFromCentralInertia(
        arm.mass_kg, com, RotationalInertia(i_xx, i_yy, i_zz, i_xy, i_xz, i_yz)))


def add_dozer_plant(builder: DiagramBuilder, model_file: str | None = None,
                    body_drives: bool = False):
    """Adds a continuous MultibodyPlant (with its SceneGraph) holding the dozer model (the
    arm's mass properties of other ArmParams go into a Context: `set_arm_mass_properties`).
    With body_drives, each body joint's actuator (the model file's, one per joint) gets the
    reflected inertia `BODY_DRIVE_INERTIA`, for `body_drive`."""
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    Parser(plant).AddModels(model_file or default_model_file())
    if body_drives:
        for drive in _body_drives(plant):
            drive.set_default_rotor_inertia(BODY_DRIVE_INERTIA)
            drive.set_default_gear_ratio(1.0)
    plant.Finalize()
    plant.set_name("plant")
    return plant, scene_graph


BODY_DRIVE_INERTIA = 1.0e12
"""Reflected inertia of each body joint's drive (kg on x and z, kg m^2 on pitch; `body_drive`).
Against the body's own ~2e4 kg and the forces on it not compensated (inertial ones of order
2e4 N while it pitches, the edge load's 2e4 N), the drive's acceleration misses the commanded
one by about 2e4 / 1e12 = 2e-8 m/s^2, which the drive's PD correction holds to ~2e-11 m: far
below the integrator's error."""


def velocity_indices(plant: MultibodyPlant) -> tuple[list[int], int]:
    """Velocity indices of the body joints (x, z, pitch) and of joint 1."""
    body = [plant.GetJointByName(name).velocity_start() for name in BODY_JOINTS]
    return body, plant.GetJointByName(ARM_JOINT).velocity_start()


def position_indices(plant: MultibodyPlant) -> tuple[list[int], int]:
    """Position indices of the body joints (x, z, pitch) and of joint 1."""
    body = [plant.GetJointByName(name).position_start() for name in BODY_JOINTS]
    return body, plant.GetJointByName(ARM_JOINT).position_start()


def named_state(plant: MultibodyPlant, positions, velocities) -> np.ndarray:
    """The plant's [q, v] from values named by joint: positions and velocities of
    (body_x, body_z, body_pitch, joint1), in that order."""
    q = np.zeros(plant.num_positions())
    v = np.zeros(plant.num_velocities())
    for name, qi, vi in zip((*BODY_JOINTS, ARM_JOINT), positions, velocities, strict=True):
        joint = plant.GetJointByName(name)
        q[joint.position_start()] = qi
        v[joint.velocity_start()] = vi
    return np.concatenate([q, v])


def check_plant_matches(plant: MultibodyPlant, arm: ArmParams, context=None,
                        tol: float = 1e-9) -> None:
    """Raises ValueError naming the ArmParams field that the plant contradicts in `context`
    (its default context if None: the model file's values)."""
    context = plant.CreateDefaultContext() if context is None else context
    arm_body = plant.GetBodyByName(ARM_BODY)
    joint = plant.GetJointByName(ARM_JOINT)
    inertia = arm_body.CalcSpatialInertiaInBodyFrame(context)
    com = inertia.get_com()
    iyy_about_joint = inertia.CalcRotationalInertia().get_moments()[1]
    edge = plant.GetFrameByName(EDGE_FRAME).GetFixedPoseInBodyFrame().translation()
    joint_in_body = joint.frame_on_parent().GetFixedPoseInBodyFrame().translation()
    checks = [
        ("mass_kg", inertia.get_mass(), arm.mass_kg),
        ("com_distance_m", com[0], arm.com_distance_m),
        ("com_distance_m (com must lie on the arm frame's x axis)", abs(com[2]), 0.0),
        ("inertia_about_joint_kg_m2", iyy_about_joint, arm.inertia_about_joint_kg_m2),
        ("edge_position_in_arm_m[0]", edge[0], arm.edge_position_in_arm_m[0]),
        ("edge_position_in_arm_m[1]", edge[2], arm.edge_position_in_arm_m[1]),
        ("joint_position_in_body_m[0]", joint_in_body[0], arm.joint_position_in_body_m[0]),
        ("joint_position_in_body_m[1]", joint_in_body[2], arm.joint_position_in_body_m[1]),
    ]
    for name, in_model, in_params in checks:
        if abs(in_model - in_params) > tol * max(1.0, abs(in_params)):
            raise ConfigurationError(
                f"ArmParams.{name} = {in_params} but the plant has {in_model}: "
                "edit the parameters or the model file so that they agree")


def _body_drives(plant: MultibodyPlant) -> list:
    """The actuators of the body joints, in BODY_JOINTS order."""
    drives = {plant.get_joint_actuator(i).joint().name(): plant.get_joint_actuator(i)
              for i in plant.GetJointActuatorIndices()}
    missing = [name for name in BODY_JOINTS if name not in drives]
    if missing:
        raise ConfigurationError(f"the model file has no actuator on the body joints {missing}")
    return [drives[name] for name in BODY_JOINTS]


def body_drive(plant: MultibodyPlant, plant_context=None,
               correction_frequency_rad_s: float = 30.0) -> Diagram:
    """The body joints' drives' command that makes the plant's body follow a prescribed motion,
    for a plant with body drives (`add_dozer_plant(body_drives=True)`): a Diagram of C++
    systems, so the MultibodyPlant integrates the body and the arm in its own C++ dynamics with
    no Python call.

    A drive of reflected inertia I commanded u = I a_cmd - g_b(q) makes its joint's
    acceleration a_cmd to within (the other forces on the body) / I (`BODY_DRIVE_INERTIA`):
    the gravity compensation g_b (Drake's InverseDynamics, at `plant_context`'s mass
    parameters: pass the one with the arm's, `set_arm_mass_properties`) takes the largest of
    them, the weight, so a machine at rest is exactly at rest. The body's inertial coupling
    reaches the arm through the plant's own dynamics, as the computed torque through the mass
    matrix that this replaces did. a_cmd is the desired acceleration plus a PD correction of
    the integration drift (kp = w^2, kd = 2 w; 30 rad/s as before).

    Input ports:
      desired_state: the body's [x, z, pitch], their rates and accelerations (9; m, rad; from
        BodyMotionSource's state, or TerrainBodyMotion's three outputs multiplexed).
      plant_state: the plant's [q, v].
    Output ports:
      actuation: the plant's actuation input: the drives' forces [f_x (N), f_z (N),
        tau_pitch (N m)] in their actuators' places, zero on joint 1's actuator.
    """
    drives = _body_drives(plant)
    inertia = np.array([drive.default_reflected_inertia() for drive in drives])
    if not np.all(inertia == BODY_DRIVE_INERTIA):
        raise ConfigurationError("body_drive: the plant needs its body drives "
                                 "(add_dozer_plant(body_drives=True))")
    kp, kd = correction_frequency_rad_s**2, 2.0 * correction_frequency_rad_s
    body_q, _ = position_indices(plant)
    body_v, _ = velocity_indices(plant)
    nq, nv = plant.num_positions(), plant.num_velocities()
    nx, nu = plant.num_multibody_states(), plant.num_actuators()
    rows = [int(drive.index()) for drive in drives]  # actuation vector order: actuator index
    desired, feedback, select = np.zeros((nu, 9)), np.zeros((nu, nx)), np.zeros((nu, nv))
    for axis, row in enumerate(rows):
        desired[row, [axis, 3 + axis, 6 + axis]] = inertia[axis] * np.array([kp, kd, 1.0])
        feedback[row, body_q[axis]] = -inertia[axis] * kp
        feedback[row, nq + body_v[axis]] = -inertia[axis] * kd
        select[row, body_v[axis]] = 1.0
    builder = DiagramBuilder()
    from_desired = builder.AddNamedSystem("desired_gain", MatrixGain(desired))
    from_state = builder.AddNamedSystem("state_gain", MatrixGain(feedback))
    gravity = builder.AddNamedSystem("gravity_compensation", InverseDynamics(
        plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation, plant_context))
    on_drives = builder.AddNamedSystem("gravity_on_drives", MatrixGain(select))
    total = builder.AddNamedSystem("sum", Adder(3, nu))
    builder.Connect(gravity.get_output_port_generalized_force(), on_drives.get_input_port())
    for i, part in enumerate((from_desired, from_state, on_drives)):
        builder.Connect(part.get_output_port(), total.get_input_port(i))
    builder.ExportInput(from_desired.get_input_port(), "desired_state")
    builder.ExportInput(from_state.get_input_port(), "plant_state")
    builder.ConnectInput("plant_state", gravity.get_input_port_estimated_state())
    builder.ExportOutput(total.get_output_port(), "actuation")
    drive = builder.Build()
    drive.set_name("body_driver")
    return drive


class _PlantStateUser(LeafSystem):
    """Base for systems that evaluate the plant's kinematics or dynamics at its current state.

    The plant is a sibling in the diagram, so its own Context cannot be reached from this
    system's. Each Context of this system holds a plant Context of its own instead, in a cache
    entry that is set to the plant_state input whenever that input changes (`plant_context`),
    so one diagram serves any number of Contexts.
    """

    def __init__(self, plant: MultibodyPlant):
        super().__init__()
        self._plant = plant
        self._plant_state = self.DeclareVectorInputPort("plant_state",
                                                        plant.num_multibody_states())
        self._plant_context = self.DeclareCacheEntry(
            "plant context at plant_state",
            ValueProducer(allocate=lambda: AbstractValue.Make(plant.CreateDefaultContext()),
                          calc=self._calc_plant_context),
            prerequisites_of_calc={self._plant_state.ticket()})

    def _calc_plant_context(self, context, value) -> None:
        self._plant.SetPositionsAndVelocities(value.get_mutable_value(),
                                              self._plant_state.Eval(context))

    def plant_context(self, context):
        """The plant's Context at this system's plant_state input."""
        return self._plant_context.Eval(context)


class BladeEdgeSensor(LeafSystem):
    """World position of the blade's cutting edge frame.

    It reads the body poses the plant has computed for its own dynamics (no plant Context of
    its own to set on every change of state: the soil and the terrain read the edge on every
    derivative evaluation), and composes the edge frame's fixed pose in its body as the
    frame's CalcPoseInWorld does (X_WB * X_BE).

    Input ports:
      body_poses: the plant's body poses in the world (its body_poses output).
    Output ports:
      edge_position: [x, z] of the blade_edge frame in the world (m).
    """

    def __init__(self, plant: MultibodyPlant):
        super().__init__()
        edge = plant.GetFrameByName(EDGE_FRAME)
        self._body = int(edge.body().index())
        self._edge_in_body = edge.GetFixedPoseInBodyFrame()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.DeclareVectorOutputPort("edge_position", 2, self._calc,
                                     prerequisites_of_calc={self._poses.ticket()})

    def _calc(self, context, output: BasicVector):
        pose = self._poses.Eval(context)[self._body] @ self._edge_in_body
        p = pose.translation()
        output.SetFromVector([p[0], p[2]])


class EdgeForceToGeneralized(_PlantStateUser):
    """Maps a force on the blade's cutting edge into the plant's generalized forces (J^T F).

    Input ports:
      plant_state: the plant's [q, v].
      edge_force: [f_x, f_z] world-frame force on the cutting edge (N); [0, -20e3] is the
        paper's 20 kN pulling the blade down.
    Output ports:
      generalized_force: the plant's generalized forces (N and N m, one per velocity).
    """

    def __init__(self, plant: MultibodyPlant):
        super().__init__(plant)
        self._edge = plant.GetFrameByName(EDGE_FRAME)
        self._edge_force = self.DeclareVectorInputPort("edge_force", 2)
        self.DeclareVectorOutputPort("generalized_force", plant.num_velocities(), self._calc)

    def _calc(self, context, output: BasicVector):
        plant_context = self.plant_context(context)
        jacobian = self._plant.CalcJacobianTranslationalVelocity(
            plant_context, JacobianWrtVariable.kV, self._edge, np.zeros(3),
            self._plant.world_frame(), self._plant.world_frame())
        f_x, f_z = self._edge_force.Eval(context)
        output.SetFromVector(jacobian.T @ np.array([f_x, 0.0, f_z]))


class EdgeForceOnBlade(LeafSystem):
    """A force on the blade's cutting edge as the MultibodyPlant's applied spatial force, so that
    the plant maps it into its generalized forces (J^T F) in its own C++ dynamics: no plant
    Context, no Jacobian in Python (`EdgeForceToGeneralized` computes the same J^T F for the
    logs).

    Input ports:
      edge_force: [f_x, f_z] world-frame force on the cutting edge (N).
    Output ports:
      spatial_force: one ExternallyAppliedSpatialForce on the arm body at the edge point, for
        the plant's applied_spatial_force input.
    """

    def __init__(self, plant: MultibodyPlant):
        super().__init__()
        edge = plant.GetFrameByName(EDGE_FRAME)
        self._body = edge.body().index()
        self._point = edge.GetFixedPoseInBodyFrame().translation().copy()
        self._edge_force = self.DeclareVectorInputPort("edge_force", 2)
        # Computed again only when the force changes (not on every change of time or state):
        # with a constant load, once per run.
        self.DeclareAbstractOutputPort(
            "spatial_force", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc, prerequisites_of_calc={self._edge_force.ticket()})

    def _calc(self, context, value) -> None:
        f_x, f_z = self._edge_force.Eval(context)
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._body
        force.p_BoBq_B = self._point
        force.F_Bq_W = SpatialForce(np.zeros(3), np.array([f_x, 0.0, f_z]))
        value.set_value([force])


class ConstantSource(LeafSystem):
    """A constant vector output, held as the system's numeric parameter.

    Drake's ConstantVectorSource declares its output with the default prerequisites (every
    source, time included), so whatever reads it is computed again at every change of time:
    on every derivative evaluation. This output depends on its parameter alone, so a Python
    system reading it (`EdgeForceOnBlade`) is computed once per run.

    Output ports:
      y0: the value (the port's name as ConstantVectorSource's, so either can stand in).
    Numeric parameter: the value (`set_value` changes it in a Context).
    """

    def __init__(self, value):
        super().__init__()
        value = np.asarray(value, dtype=float)
        self._index = self.DeclareNumericParameter(BasicVector(value))
        self.DeclareVectorOutputPort("y0", len(value), self._calc,
                                     prerequisites_of_calc={self.all_parameters_ticket()})

    def set_value(self, context, value) -> None:
        """Sets the value in `context` (this system's own)."""
        context.get_mutable_numeric_parameter(self._index).SetFromVector(value)

    def _calc(self, context, output: BasicVector) -> None:
        output.SetFrom(context.get_numeric_parameter(self._index))
