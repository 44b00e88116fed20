"""Machine parameters of the dozer blade lift system: one typed place, SI units in every field name.

The paper (Section II) gives the equations but not the numbers. The defaults below describe a
20 t class crawler dozer (Caterpillar D6 / Komatsu D65 class: operating mass 18-22 t, semi-U
blade of 3.5-4 m^3, two lift cylinders of about 110 mm bore). Each default carries its reasoning
in the field's docstring. Values were chosen from the physics of such a machine, never tuned to
make a controller look good; the controller's model follows these parameters unless a mismatch is
set on purpose (Scenario.model, Scenario.model_error).

Frames (all planar, in the vehicle's x-z plane; angles positive counter-clockwise seen from the
machine's right side, i.e. nose/blade up):
- body frame B: origin on the ground under the middle of the track contact length, x forward,
  z up; the body-motion source prescribes its world x, z and pitch.
- arm frame A: origin at joint 1 (the push-arm trunnion), rotated by theta1 from B, x axis
  pointing at the centre of mass of push-arm + blade, so that eq. (1)'s gravity term is
  -m g d cos(theta1) for a level body.

Every dataclass validates itself on construction (``__post_init__``) and names the offending
field and the accepted range in its error.
"""


import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np


def _require(condition: bool, name: str, accepted: str, value) -> None:
    if not condition:
        raise ValueError(f"{name} = {value!r} is invalid: accepted {accepted}")


def check_knots(owner: str, abscissa_name: str, abscissa, nonnegative: bool = False,
                **series) -> None:
    """Knots of a curve: a strictly increasing, finite abscissa (>= 0 if `nonnegative`) and,
    per named series, one finite value per knot. Errors name `owner.field`."""
    a = np.asarray(abscissa, dtype=float)
    _require(a.ndim == 1 and a.size >= 1 and bool(np.all(np.isfinite(a))),
             f"{owner}.{abscissa_name}", "a list of at least one finite value", abscissa)
    _require(bool(np.all(np.diff(a) > 0)), f"{owner}.{abscissa_name}",
             "strictly increasing values", abscissa)
    _require(not nonnegative or a[0] >= 0, f"{owner}.{abscissa_name}", "values >= 0",
             abscissa)
    for name, values in series.items():
        _require(len(values) == a.size and all(math.isfinite(v) for v in values),
                 f"{owner}.{name}", f"{a.size} finite values (one per entry of {abscissa_name})",
                 values)


def _positive(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(
            isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and value > 0,
            f"{type(obj).__name__}.{name}",
            "a finite value > 0",
            value,
        )


def _non_negative(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(
            isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and value >= 0,
            f"{type(obj).__name__}.{name}",
            "a finite value >= 0",
            value,
        )


@dataclass
class OpeningTable:
    """Relative opening eps = Q / Q_max of one flow path against spool position (paper Fig. 3).

    The spool position is normalised so that the command u in [-1, 1] is the steady spool
    position. A path that opens for a positive spool (P->A, B->T) is looked up at x_v, one that
    opens for a negative spool (P->B, A->T) at -x_v, so every table is given on [0, 1].
    Between breakpoints the opening is interpolated linearly; beyond the last one it is held.
    """

    spool_position: list[float] = field(default_factory=list)
    """Breakpoints of normalised spool travel in the opening direction, strictly increasing,
    starting at 0 and ending at 1 (full stroke)."""

    opening: list[float] = field(default_factory=list)
    """Relative opening at each breakpoint, in [0, 1], non-decreasing, 0 at the first breakpoint.
    Leading zeros make the deadband (overlap) of the spool."""

    def validate(self, name: str) -> None:
        x = np.asarray(self.spool_position, dtype=float)
        e = np.asarray(self.opening, dtype=float)
        _require(x.ndim == 1 and x.size >= 2, f"{name}.spool_position", "at least 2 breakpoints",
                 self.spool_position)
        _require(e.shape == x.shape, f"{name}.opening", f"{x.size} values (one per breakpoint)",
                 self.opening)
        _require(bool(np.all(np.diff(x) > 0)), f"{name}.spool_position",
                 "strictly increasing breakpoints", self.spool_position)
        _require(x[0] == 0.0 and x[-1] == 1.0, f"{name}.spool_position",
                 "breakpoints from 0.0 to 1.0", self.spool_position)
        _require(bool(np.all(np.diff(e) >= 0)), f"{name}.opening",
                 "a monotone non-decreasing table", self.opening)
        _require(e[0] == 0.0 and bool(np.all((e >= 0) & (e <= 1))), f"{name}.opening",
                 "values in [0, 1] starting at 0", self.opening)
        _require(e[-1] > 0.0, f"{name}.opening", "a path that opens (last value > 0)",
                 self.opening)

    def deadband(self) -> float:
        """Spool travel before the path starts to open."""
        x = np.asarray(self.spool_position)
        e = np.asarray(self.opening)
        return float(x[np.nonzero(e > 0)[0][0] - 1])


def _meter_in_table() -> OpeningTable:
    # Progressive metering notches: 15 % overlap (deadband), then a slow start for fine control
    # and full opening at full stroke, the shape of Fig. 3's supply paths.
    return OpeningTable(
        spool_position=[0.0, 0.15, 0.3, 0.5, 0.7, 0.85, 1.0],
        opening=[0.0, 0.0, 0.06, 0.25, 0.55, 0.8, 1.0],
    )


def _meter_out_table() -> OpeningTable:
    # Return paths open a little before the supply paths (10 % overlap) and faster, as on
    # mobile valves, so that the outlet never throttles harder than the inlet.
    return OpeningTable(
        spool_position=[0.0, 0.10, 0.3, 0.5, 0.7, 0.85, 1.0],
        opening=[0.0, 0.0, 0.12, 0.35, 0.65, 0.85, 1.0],
    )


@dataclass
class ValveParams:
    """Proportional directional valve of the lift function (paper eqs. 4-8, Fig. 3)."""

    natural_frequency_rad_s: float = 2 * math.pi * 10.0
    """Spool natural frequency omega_n of eq. (4). Pilot-operated mobile valves of this size
    reach a -90 deg bandwidth of 8-12 Hz; 10 Hz."""

    damping_ratio: float = 0.7
    """Spool damping xi of eq. (4); 0.6-0.8 is typical of a tuned spool position loop."""

    rated_flow_m3_s: float = 200.0 / 60000.0
    """Rated flow Q_N of one metering edge at the rated pressure drop: 200 L/min, the implement
    pump flow of a 20 t dozer."""

    rated_pressure_drop_pa: float = 3.5e6
    """Pressure drop per metering edge at which the rated flow is given (35 bar, a common
    catalogue rating)."""

    laminar_transition_pa: float = 0.1e6
    """Pressure drop below which the orifice flow turns from turbulent (sqrt) to laminar
    (linear), see physics.signed_sqrt. 0.1 MPa changes the flow by 0.25 % at 1 MPa and by less
    than 0.01 % at the 5-20 MPa drops of normal metering; 0 gives the paper's exact eq. (8)."""

    table_pa: OpeningTable = field(default_factory=_meter_in_table)
    """Opening of the supply -> chamber A (piston side) path, opening for x_v > 0."""

    table_pb: OpeningTable = field(default_factory=_meter_in_table)
    """Opening of the supply -> chamber B (rod side) path, opening for x_v < 0."""

    table_at: OpeningTable = field(default_factory=_meter_out_table)
    """Opening of the chamber A -> return path, opening for x_v < 0."""

    table_bt: OpeningTable = field(default_factory=_meter_out_table)
    """Opening of the chamber B -> return path, opening for x_v > 0."""

    def __post_init__(self):
        _positive(self, "natural_frequency_rad_s", "damping_ratio", "rated_flow_m3_s",
                  "rated_pressure_drop_pa")
        _non_negative(self, "laminar_transition_pa")
        for name in ("table_pa", "table_pb", "table_at", "table_bt"):
            getattr(self, name).validate(f"ValveParams.{name}")

    @property
    def flow_coefficient_m3_s_sqrt_pa(self) -> float:
        """K_v of eqs. (5)-(6): Q = K_v eps sqrt(dp), from the rated point."""
        return self.rated_flow_m3_s / math.sqrt(self.rated_pressure_drop_pa)


@dataclass
class CylinderParams:
    """One of the two identical lift cylinders and its supply (paper eqs. 9-12).

    Chamber A is the piston (cap) side, chamber B the rod side. Extending the cylinder lowers the
    blade. The valve flow is split evenly between the two cylinders (paper Sec. II-B).
    """

    count: int = 2
    """Number of identical lift cylinders in parallel (one each side of the machine)."""

    bore_m: float = 0.110
    """Piston diameter. 110 mm is the lift cylinder bore of D6/D65-class dozers."""

    rod_m: float = 0.070
    """Rod diameter; 70 mm gives an area ratio A_a / A_b of 1.68."""

    stroke_m: float = 1.22
    """Piston stroke x_max. Chosen with the mounting geometry so that the blade reaches about
    0.68 m below and 1.12 m above the ground at the stroke's ends, covering the working range
    (ArmParams.working_range_rad: 0.6 m dig depth, 1.05 m lift height, typical of this class)."""

    closed_length_m: float = 1.50
    """Pin-to-pin length of the fully retracted cylinder (stroke + 0.28 m of piston, gland and
    eyes)."""

    dead_volume_a_m3: float = 1.0e-3
    """Oil volume on the A side that the piston does not sweep: end clearance plus about 2.5 m of
    1" hose between valve and cylinder. It keeps eq. (9) finite at x = 0."""

    dead_volume_b_m3: float = 1.0e-3
    """As dead_volume_a_m3 for the B side (keeps eq. (10) finite at x = x_max)."""

    supply_pressure_pa: float = 20.0e6
    """Supply pressure p_s, taken constant as in the paper: a 20 MPa load-sensing implement
    circuit at full demand."""

    return_pressure_pa: float = 0.3e6
    """Return line pressure p_r (absolute): tank line back-pressure of a few bar."""

    relief_pressure_pa: float = 25.0e6
    """Port relief setting. Above it a relief valve opens to tank (chamber limit)."""

    relief_conductance_m3_s_pa: float = 200.0 / 60000.0 / 2.0e6
    """Linear conductance of the port relief above its setting: full pump flow at 2 MPa
    override."""

    makeup_conductance_m3_s_pa: float = 200.0 / 60000.0 / 0.5e6
    """Linear conductance of the anti-cavitation (make-up) check valve that lets return oil into
    a chamber whose pressure falls below the return pressure: full pump flow at 0.5 MPa
    depression. Below zero absolute pressure the chamber cavitates instead (physics.py)."""

    bulk_modulus_pa: float = 1.2e9
    """Effective bulk modulus beta of oil with hoses and a little entrained air (pure mineral oil
    is 1.5-1.8 GPa; hoses bring the effective value to about 1.0-1.4 GPa)."""

    coulomb_friction_n: float = 1200.0
    """Coulomb friction f_c of eq. (12), per cylinder: about 0.6 % of the 190 kN stall force,
    typical of rod and piston seals of this size."""

    static_friction_n: float = 2000.0
    """Static (breakaway) friction f_s of eq. (12), per cylinder."""

    stribeck_velocity_m_s: float = 0.02
    """Stribeck velocity v_s of eq. (12)."""

    viscous_friction_n_s_m: float = 8000.0
    """Viscous friction coefficient b_c of eq. (12), per cylinder (1.6 kN at 0.2 m/s)."""

    friction_regularization_m_s: float = 1.0e-3
    """The plant replaces sign(xdot) of eq. (12) by tanh(xdot / this): a 1 mm/s stick band.
    A true sign makes a continuous integrator chatter at rest; this band is 20x below the
    Stribeck velocity and 100x below working speeds."""

    end_stop_stiffness_n_m: float = 1.0e8
    """Stiffness of the mechanical end stop that acts when the piston is pushed past 0 or
    x_max (steel on steel through the cushion)."""

    end_stop_damping_n_s_m: float = 2.0e6
    """Damping of the end stop (about critical for the 3 t equivalent mass at the piston)."""

    def __post_init__(self):
        _require(isinstance(self.count, int) and self.count >= 1, "CylinderParams.count",
                 "an integer >= 1", self.count)
        _positive(self, "bore_m", "rod_m", "stroke_m", "closed_length_m", "dead_volume_a_m3",
                  "dead_volume_b_m3", "supply_pressure_pa", "bulk_modulus_pa",
                  "relief_pressure_pa", "relief_conductance_m3_s_pa",
                  "makeup_conductance_m3_s_pa", "end_stop_stiffness_n_m",
                  "friction_regularization_m_s", "stribeck_velocity_m_s")
        _non_negative(self, "return_pressure_pa", "coulomb_friction_n", "static_friction_n",
                      "viscous_friction_n_s_m", "end_stop_damping_n_s_m")
        _require(self.rod_m < self.bore_m, "CylinderParams.rod_m",
                 f"a diameter < bore_m = {self.bore_m}", self.rod_m)
        _require(self.return_pressure_pa < self.supply_pressure_pa,
                 "CylinderParams.return_pressure_pa",
                 f"a pressure < supply_pressure_pa = {self.supply_pressure_pa}",
                 self.return_pressure_pa)
        _require(self.relief_pressure_pa > self.supply_pressure_pa,
                 "CylinderParams.relief_pressure_pa",
                 f"a pressure > supply_pressure_pa = {self.supply_pressure_pa}",
                 self.relief_pressure_pa)
        _require(self.static_friction_n >= self.coulomb_friction_n,
                 "CylinderParams.static_friction_n",
                 f"a force >= coulomb_friction_n = {self.coulomb_friction_n}",
                 self.static_friction_n)

    @property
    def area_a_m2(self) -> float:
        """Piston-side area A_a."""
        return math.pi / 4 * self.bore_m**2

    @property
    def area_b_m2(self) -> float:
        """Rod-side (annulus) area A_b."""
        return math.pi / 4 * (self.bore_m**2 - self.rod_m**2)


@dataclass
class ArmParams:
    """Push-arm + blade as one rigid body on joint 1 (paper eq. 1) and its lift geometry (eqs. 2-3).

    The kinematic values here must agree with the model file ``dozer_drake/models/dozer.sdf``
    (``check_plant_matches`` raises naming the field if not); the mass, centre of mass and
    inertia are set as the plant Context's parameters (``plant.set_arm_mass_properties``).
    """

    mass_kg: float = 3200.0
    """m of eq. (1): semi-U blade (about 2.3 t) plus both push arms and trunnions (about 0.9 t)."""

    com_distance_m: float = 2.85
    """d of eq. (1): trunnion to the centre of mass, weighted from the blade's centre (3.3 m
    ahead of the trunnion) and the push arms' (1.7 m)."""

    inertia_about_joint_kg_m2: float = 28000.0
    """J_b of eq. (1) about joint 1: m d^2 = 26 000 kg m^2 plus the blade's own inertia about its
    centre of mass (about 2 000 kg m^2 for a 4 m x 1.2 m plate with its bracing)."""

    joint_position_in_body_m: list[float] = field(default_factory=lambda: [-0.20, 0.65])
    """Joint 1 (trunnion) position [x, z] in the body frame: slightly behind mid-track, 0.65 m up
    on the track frame."""

    edge_position_in_arm_m: list[float] = field(default_factory=lambda: [3.35, -0.62])
    """Blade cutting edge position [x, z] in the arm frame: 3.15 m ahead of the body origin and
    3 cm above the ground when theta1 = 0."""

    l11_m: float = 2.30
    """L11 of eqs. (2)-(3): joint 1 to the cylinder's body-side pin (on the radiator guard)."""

    l12_m: float = 3.10
    """L12 of eqs. (2)-(3): joint 1 to the cylinder's blade-side pin (top rear of the blade)."""

    beta1_rad: float = 0.80
    """beta1 of eqs. (2)-(3): the angle at joint 1 between the two pins when theta1 = 0; the angle
    between them is beta1 - theta1."""

    arm_pin_angle_rad: float = 0.08
    """Direction of the blade-side pin from joint 1 in the arm frame (drawing only: eqs. 2-3
    need just the distances and beta1)."""

    working_range_rad: list[float] = field(default_factory=lambda: [-0.20, 0.30])
    """[lowest, highest] theta1 the machine must reach: the blade edge about 0.6 m below and
    1.0 m above the ground with the body level. The cylinder stroke must cover it."""

    def __post_init__(self):
        _positive(self, "mass_kg", "com_distance_m", "inertia_about_joint_kg_m2", "l11_m",
                  "l12_m")
        _require(0 < self.beta1_rad < math.pi, "ArmParams.beta1_rad", "an angle in (0, pi)",
                 self.beta1_rad)
        md2 = self.mass_kg * self.com_distance_m**2
        _require(self.inertia_about_joint_kg_m2 >= md2, "ArmParams.inertia_about_joint_kg_m2",
                 f"a value >= mass_kg * com_distance_m^2 = {md2:.1f} (parallel-axis theorem)",
                 self.inertia_about_joint_kg_m2)
        lo_hi = self.working_range_rad
        _require(len(lo_hi) == 2 and lo_hi[0] < lo_hi[1], "ArmParams.working_range_rad",
                 "[lowest, highest] with lowest < highest", lo_hi)
        for name in ("joint_position_in_body_m", "edge_position_in_arm_m"):
            value = getattr(self, name)
            _require(len(value) == 2 and all(math.isfinite(v) for v in value),
                     f"ArmParams.{name}", "two finite numbers [x, z]", value)


# ---------------------------------------------------------------------------------------------
# Sensors (what the controller reads) and the supply's pump. Defaults from datasheets of sensors
# built for mobile machines; every sensor is sampled at SensorParams.sample_period_s.


def _non_negative_list(owner: str, name: str, values, size: int) -> None:
    _require(len(values) == size and all(
        isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in values),
        f"{owner}.{name}", f"{size} finite values >= 0", values)


@dataclass
class JointSensorParams:
    """Joint 1: an absolute rotary angle sensor on the trunnion and a MEMS gyro on the push arm.

    The rate is not differentiated from the angle (at a 14-bit resolution and 100 Hz that would
    be 38 mrad/s of quantisation noise): machine-control kits put an IMU on each moving link
    and take the joint rate as the link's gyro rate minus the body's."""

    angle_resolution_rad: float = 2 * math.pi / 2**14
    """Quantum of the angle: a 14-bit single-turn absolute sensor (0.38 mrad), the resolution of
    non-contacting Hall angle sensors for mobile machines (Novotechnik RSC-2800, Bosch Rexroth
    BODAS AN2 class: 12-14 bit over 360 deg). 0: no quantisation."""
    angle_noise_rad: float = 0.05e-3
    """Standard deviation of the angle's electrical noise per sample (rad), below one quantum
    as in those datasheets (noise well below the resolution)."""
    angle_bias_rad: float = 0.0
    """Constant angle offset (rad): zero after the installation's zero calibration."""
    rate_noise_rad_s: float = 0.86e-3
    """Standard deviation of the gyro rate per sample (rad/s): the Xsens MTi-1 datasheet's rate
    noise density 0.007 deg/s/sqrt(Hz) over the 50 Hz Nyquist band of a 100 Hz sample rate:
    0.007 * sqrt(50) = 0.05 deg/s."""
    rate_bias_rad_s: float = 4.85e-5
    """Gyro bias (rad/s): the MTi-1's in-run bias instability of 10 deg/h."""

    def __post_init__(self):
        _non_negative(self, "angle_resolution_rad", "angle_noise_rad", "rate_noise_rad_s")
        for name in ("angle_bias_rad", "rate_bias_rad_s"):
            _require(math.isfinite(getattr(self, name)) and abs(getattr(self, name)) < 0.1,
                     f"JointSensorParams.{name}", "a bias in (-0.1, 0.1)", getattr(self, name))


@dataclass
class PressureSensorParams:
    """Both chamber pressures: thin-film pressure transmitters of mobile hydraulics (Bosch
    Rexroth BODAS PR4, WIKA MH-3, Danfoss MBS 1250 class: 0-420 bar range, accuracy about
    +-0.5 % of full scale, response time of 1-2 ms, 12-bit ratiometric or CAN output)."""

    full_scale_pa: float = 42.0e6
    """Measuring range (Pa): 420 bar, the range above a 250 bar relief setting."""
    noise_pa: float = 0.05e6
    """Standard deviation of the noise per sample (Pa): 0.12 % of full scale, a quarter of the
    +-0.5 % accuracy class (the rest is bias and non-linearity)."""
    bias_pa: list[float] = field(default_factory=lambda: [0.1e6, -0.1e6])
    """Constant offsets of the A and B transmitters (Pa): 0.25 % of full scale each, of
    opposite signs (the worst case for the cylinder force they add up to)."""
    resolution_bits: int = 12
    """Quantisation of the output: 2^bits steps over full_scale_pa (12 bit: 10.3 kPa). 0: none."""
    time_constant_s: float = 1.0e-3
    """First-order lag of the transmitter (s): a 10-90 % response time of about 2 ms is
    tau = 2.2 ms / 2.2 = 1 ms. Discretised exactly at the sample period."""

    def __post_init__(self):
        _positive(self, "full_scale_pa")
        _non_negative(self, "noise_pa", "time_constant_s")
        _require(len(self.bias_pa) == 2 and all(math.isfinite(b) and abs(b) < self.full_scale_pa
                                                for b in self.bias_pa),
                 "PressureSensorParams.bias_pa", "[bias_a, bias_b] within +-full_scale_pa",
                 self.bias_pa)
        _require(isinstance(self.resolution_bits, int) and 0 <= self.resolution_bits <= 24,
                 "PressureSensorParams.resolution_bits", "an integer in [0, 24] (0: none)",
                 self.resolution_bits)

    @property
    def quantum_pa(self) -> float:
        return self.full_scale_pa / 2**self.resolution_bits if self.resolution_bits else 0.0


@dataclass
class BodySensorParams:
    """The body: an IMU on the chassis (pitch from its fused inclination, pitch rate from its
    gyro) and the ground speed (GNSS velocity, as a dozer with machine control has)."""

    pitch_noise_rad: float = 1.7e-4
    """Standard deviation of the pitch per sample (rad): the 0.01 deg resolution/noise of
    dynamic inclination sensors of mobile machines."""
    pitch_bias_rad: float = 8.7e-4
    """Pitch offset (rad): 0.05 deg, half the +-0.1 deg static accuracy of those sensors (an
    installation calibrated once)."""
    pitch_rate_noise_rad_s: float = 0.86e-3
    """Gyro rate noise per sample (rad/s), as JointSensorParams.rate_noise_rad_s."""
    pitch_rate_bias_rad_s: float = 4.85e-5
    """Gyro bias (rad/s), as JointSensorParams.rate_bias_rad_s."""
    speed_noise_m_s: float = 0.05
    """Standard deviation of the forward speed (m/s): the u-blox ZED-F9P datasheet's velocity
    accuracy of 0.05 m/s."""
    position_noise_m: float = 0.0
    """Standard deviation of the body's x and z (m). RTK GNSS gives about 0.01 m (ZED-F9P:
    0.01 m + 1 ppm); 0 by default: the body position is read exactly, only the pitch, pitch
    rate and speed are sensed."""

    def __post_init__(self):
        _non_negative(self, "pitch_noise_rad", "pitch_rate_noise_rad_s", "speed_noise_m_s",
                      "position_noise_m")
        for name in ("pitch_bias_rad", "pitch_rate_bias_rad_s"):
            _require(math.isfinite(getattr(self, name)) and abs(getattr(self, name)) < 0.1,
                     f"BodySensorParams.{name}", "a bias in (-0.1, 0.1)", getattr(self, name))


@dataclass
class FusionParams:
    """The complementary filters between the sensors and the controller
    (`systems.measurement_filter`): each angle fused with its rate gyro over a time constant
    tau. For white angle noise s_q and gyro noise s_v per sample, the fused angle's error is
    least at tau = s_q / s_v (the module's docstring). 0: the measured angle, unfiltered."""

    joint_time_constant_s: float = 0.14
    """Joint 1 (s): s_q = 0.12 mrad (the 14-bit quantum's 0.11 mrad uniform rounding and the
    0.05 mrad noise) over the push-arm gyro's s_v = 0.86 mrad/s."""
    pitch_time_constant_s: float = 0.2
    """Body pitch (s): the inclination's s_q = 0.17 mrad over the chassis gyro's 0.86 mrad/s.
    The gyro's bias (4.85e-5 rad/s) then leaves 0.01 mrad, against the inclination's own
    0.87 mrad offset, which no filter sees."""

    def __post_init__(self):
        for name in ("joint_time_constant_s", "pitch_time_constant_s"):
            value = getattr(self, name)
            _require(math.isfinite(value) and 0.0 <= value <= 10.0, f"FusionParams.{name}",
                     "[0, 10] s (0: no filter)", value)


@dataclass
class SensorParams:
    """The sensors between the plant and everything that reads it (NMPC, previewer, load
    observer): sampled, noisy, biased, quantised signals, one zero-order hold per sample."""

    enabled: bool = False
    """Read the plant through these sensors (False: the exact plant state, no sampling)."""
    seed: int = 0
    """Seed of every sensor's noise (a counter-based generator: the same seed gives the same
    noise bit for bit)."""
    sample_period_s: float = 0.01
    """Sample period of every sensor (s), in [1e-4, 0.1]: 10 ms, the cycle of J1939/CANopen
    sensor messages on mobile machines. The NMPC's sample time must be a multiple of it."""
    measure_spool: bool = False
    """Read the spool position from a spool position sensor (valves with on-board electronics
    and an LVDT). False, as on most mobile valves: the controller predicts the spool from its
    own commands through the model's spool dynamics (eq. 4)."""
    spool_noise: float = 0.002
    """Standard deviation of the measured spool position (normalised stroke) and of its rate
    (1/s, scaled by the spool's natural frequency): 0.2 % of the stroke, an LVDT's noise."""
    joint: JointSensorParams = field(default_factory=JointSensorParams)
    pressure: PressureSensorParams = field(default_factory=PressureSensorParams)
    body: BodySensorParams = field(default_factory=BodySensorParams)
    fusion: FusionParams = field(default_factory=FusionParams)
    """The angle/gyro fusion the controller reads the joint and the pitch through."""

    def __post_init__(self):
        _require(isinstance(self.seed, int) and 0 <= self.seed < 2**63, "SensorParams.seed",
                 "an integer in [0, 2^63)", self.seed)
        _require(math.isfinite(self.sample_period_s) and 1e-4 <= self.sample_period_s <= 0.1,
                 "SensorParams.sample_period_s", "a period in [1e-4, 0.1] s",
                 self.sample_period_s)
        _non_negative(self, "spool_noise")

    @property
    def reads_spool(self) -> bool:
        """Whether the controller reads the spool state from the machine: the exact one without
        sensor models, a spool position sensor's with measure_spool. False: it predicts the
        spool from its own commands."""
        return not self.enabled or self.measure_spool


@dataclass
class SupplyParams:
    """The supply: constant pressure (the paper) or a pump of finite flow.

    Flow-limited: a fixed-displacement pump at constant speed with a pressure compensator feeds a
    supply line of volume V; p_s' = beta / V (Q_pump(p_s) - Q_valve - Q_relief(p_s)). The
    compensator destrokes the pump linearly over the last `compensator_band_pa` below
    CylinderParams.supply_pressure_pa; a relief valve above relief_pressure_pa protects it.
    When the valve asks for more than the pump gives, p_s sags."""

    flow_limited: bool = False
    """Model the pump (False: the paper's constant supply pressure)."""
    pump_flow_m3_s: float = 200.0 / 60000.0
    """Maximum pump flow (m^3/s): 200 L/min, the implement pump of a 20 t dozer (the valve's
    rated flow; a full command draws about twice that)."""
    compensator_band_pa: float = 1.0e6
    """Pressure band over which the compensator destrokes the pump from full flow to zero at
    the supply pressure setting (Pa): 10 bar, typical of pressure-compensated piston pumps."""
    line_volume_m3: float = 2.0e-3
    """Oil volume between pump and valve (m^3): pump outlet, 3 m of 1" pressure hose and the
    valve's inlet gallery."""
    relief_pressure_pa: float = 23.0e6
    """Main relief setting (Pa), above the compensator setting."""
    relief_conductance_m3_s_pa: float = 200.0 / 60000.0 / 1.0e6
    """Linear conductance of the main relief above its setting: full pump flow at 1 MPa."""

    def __post_init__(self):
        _positive(self, "pump_flow_m3_s", "compensator_band_pa", "line_volume_m3",
                  "relief_pressure_pa", "relief_conductance_m3_s_pa")


@dataclass
class UndercarriageParams:
    """The tracks riding on the ground (dozer_drake.model.ground, systems.terrain): their
    contact length and the body's elevation and pitch mode on them."""

    track_length_m: float = 3.0
    """Track contact length (m), in [1, 6]: 2.6-3.2 m on a 20 t dozer; the body frame's origin
    is at its middle."""
    frequency_hz: float = 3.0
    """Natural frequency of the body's elevation and pitch on its undercarriage and the soil,
    in [0.5, 20] Hz: a crawler's pitch mode on firm soil is at 2-4 Hz."""
    damping: float = 1.0
    """Damping ratio of that mode, in [0.1, 3] (tracks on soil are heavily damped)."""

    def __post_init__(self):
        _require(1.0 <= self.track_length_m <= 6.0, "UndercarriageParams.track_length_m",
                 "[1, 6] m", self.track_length_m)
        _require(0.5 <= self.frequency_hz <= 20, "UndercarriageParams.frequency_hz",
                 "[0.5, 20] Hz", self.frequency_hz)
        _require(0.1 <= self.damping <= 3, "UndercarriageParams.damping", "[0.1, 3]",
                 self.damping)


@dataclass
class SoilParams:
    """The cutting-force law of dozer_drake.model.cutting: linear in the edge's depth below the
    original ground (the scenario's `ground`), per metre of depth across the whole blade width.

    The law is deliberately simple (no soil pile, no blade angle, no memory of what was cut): it
    is a load that appears when the edge enters the ground and grows as it goes deeper, for
    testing the controller and the load observer against a state-dependent disturbance.
    """

    vertical_n_per_m: float = 1.0e5
    """k_vertical (N/m, >= 0): the edge is pulled down by k_vertical * depth. 1e5 N/m gives the
    paper's 20 kN test load (Fig. 8) at 0.2 m depth, about the depth of the trench of its
    scenario 2."""
    horizontal_n_per_m: float = 4.0e5
    """k_horizontal (N/m, >= 0): forward travel is resisted by k_horizontal * depth. 4e5 N/m
    gives 80 kN at 0.2 m depth. A 20 t class dozer's maximum drawbar pull is about its weight
    times a traction coefficient near 0.9 (about 180 kN on firm ground); in a moderate cut with
    a moderate soil pile, roughly half of it goes to cutting at the edge and the rest to pushing
    the pile ahead of the blade. 80 kN at 0.2 m is that half."""

    def __post_init__(self):
        _non_negative(self, "vertical_n_per_m", "horizontal_n_per_m")


@dataclass
class MachineParams:
    """Everything physical about the machine: valve, cylinders, arm and blade, supply and
    undercarriage."""

    valve: ValveParams = field(default_factory=ValveParams)
    cylinder: CylinderParams = field(default_factory=CylinderParams)
    arm: ArmParams = field(default_factory=ArmParams)
    supply: SupplyParams = field(default_factory=SupplyParams)
    undercarriage: UndercarriageParams = field(default_factory=UndercarriageParams)
    """The tracks and their compliance on the ground (read with body_motion.terrain.enabled)."""

    def __post_init__(self):
        # Consistency of the lift geometry with the stroke: the joint range is where the piston
        # is inside [0, x_max]; the cylinder must be able to reach it at all.
        a, c = self.arm, self.cylinder
        _require(self.supply.relief_pressure_pa > c.supply_pressure_pa,
                 "SupplyParams.relief_pressure_pa",
                 f"a pressure > CylinderParams.supply_pressure_pa = {c.supply_pressure_pa}",
                 self.supply.relief_pressure_pa)
        shortest = abs(a.l11_m - a.l12_m)
        longest = a.l11_m + a.l12_m
        _require(c.closed_length_m > shortest, "CylinderParams.closed_length_m",
                 f"a length > |l11_m - l12_m| = {shortest:.3f} m (else the cylinder passes "
                 "through joint 1's line and the moment arm vanishes)", c.closed_length_m)
        _require(c.closed_length_m + c.stroke_m < longest, "CylinderParams.stroke_m",
                 f"closed_length_m + stroke_m < l11_m + l12_m = {longest:.3f} m (the geometry "
                 "cannot stretch the cylinder further)", c.stroke_m)
        # That the stroke covers the working range needs the lift geometry's cylinder length,
        # a model function: dozer_drake.build.scenario_physics.check_machine checks it.

    def replace(self, **changes) -> "MachineParams":
        return dataclasses.replace(self, **changes)


@dataclass
class ValveDriverSettings:
    """The valve driver on the machine (dozer_drake.systems.valve_driver): what it does with
    the commands it receives, and when it takes the valve to its safe state (centred)."""

    watchdog_periods: float = 2.5
    """Watchdog time in controller sample times (nmpc.timing.sample_time_s), in [1, 100]:
    without a valid message for this long (see watchdog_from), the driver ramps the spool
    command to centre. 2.5: two messages lost in a row are tolerated, a third is not."""
    watchdog_from: str = "arrival"
    """What the watchdog time counts from: "arrival": the newest valid message's arrival
    (no message for the watchdog time: centre, as with one command per message), or the
    start of the plan element played, whichever is later (a plan run out, or a message older
    than its plan, is not played beyond it); "plan": the start of the plan element played
    only: the newest valid plan plays to its end, its last element for the watchdog time, then
    centre (a controller that stops leaves its whole plan played: (Nc - 1 + watchdog_periods)
    Ts after its last message)."""
    ramp_s: float = 0.02
    """Duration of the ramp of the spool command from the last valid command to centre (s), in
    [0, 1]: a ramp rather than a step, so that the closing spool does not spike the chamber
    pressures."""
    startup_s: float = 0.0
    """Commands are refused (the spool command held centred) during the driver's first
    startup_s of simulated time, in [0, 10] s. 0 in a simulation, where the controller starts
    from the same state as the machine; a machine process can set one (`dozer-drake machine
    --set valve_driver.startup_s=0.25`, as Drake's iiwa driver refuses its first 250 ms)."""
    band_m: float = 0.1
    """Automatic blade movement is limited to this band around the last reference the driver
    saw (m of world edge elevation, at the body's pitch), in (0, 10]: beyond it, commands that
    move the edge further away are replaced by centre. The reference is the controller's
    theta1_ref, sent with every command."""

    def __post_init__(self):
        _require(math.isfinite(self.watchdog_periods) and 1 <= self.watchdog_periods <= 100,
                 "ValveDriverSettings.watchdog_periods", "[1, 100] sample times",
                 self.watchdog_periods)
        _require(self.watchdog_from in ("arrival", "plan"), "ValveDriverSettings.watchdog_from",
                 "'arrival' or 'plan'", self.watchdog_from)
        _require(math.isfinite(self.ramp_s) and 0 <= self.ramp_s <= 1,
                 "ValveDriverSettings.ramp_s", "[0, 1] s", self.ramp_s)
        _require(math.isfinite(self.startup_s) and 0 <= self.startup_s <= 10,
                 "ValveDriverSettings.startup_s", "[0, 10] s", self.startup_s)
        _require(math.isfinite(self.band_m) and 0 < self.band_m <= 10,
                 "ValveDriverSettings.band_m", "(0, 10] m", self.band_m)
