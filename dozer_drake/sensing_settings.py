"""What a machine-control kit adds to the machine's own sensors, as typed data: the world-frame
sensors (a laser receiver on a blade mast, RTK GNSS antennas on blade masts or on the cab), the
suite a scenario carries, and the state estimator that fuses them (`Scenario.sensing`).

Defaults come from public datasheets and manuals of such kits, each cited in its field's
docstring. The geometry (mast and antenna points) is in the arm or body frame of
`parameters.ArmParams`, and every point reaches the world through `model.kinematics`.

No `from __future__ import annotations` here: pydrake's `yaml_load_typed` reads the dataclasses'
annotations as real types.
"""

import math
from dataclasses import dataclass, field
from typing import Optional

from dozer_drake.parameters import _non_negative, _positive, _require

SUITE_PARTS = ("laser", "gnss_blade", "gnss_cab")
"""The world-frame sensors a suite may combine ("laser+gnss_blade"); "imu_only" is none."""


def _check_intervals(owner: str, name: str, intervals) -> None:
    """[[start, end], ...] with 0 <= start < end, sorted and disjoint (s)."""
    previous_end = -math.inf
    for interval in intervals:
        _require(len(interval) == 2 and all(math.isfinite(v) for v in interval)
                 and 0 <= interval[0] < interval[1] and interval[0] >= previous_end,
                 f"{owner}.{name}", "sorted, disjoint [start, end] pairs with "
                 "0 <= start < end (s)", intervals)
        previous_end = interval[1]


def _check_period(owner: str, rate_hz: float, latency_s: float) -> None:
    _require(math.isfinite(rate_hz) and 1.0 <= rate_hz <= 100.0, f"{owner}.rate_hz",
             "a rate in [1, 100] Hz", rate_hz)
    _require(math.isfinite(latency_s) and 0.0 <= latency_s < 1.0 / rate_hz,
             f"{owner}.latency_s", f"a latency in [0, 1 / rate_hz = {1.0 / rate_hz:g}) s",
             latency_s)


@dataclass
class LaserReceiverParams:
    """A proportional laser receiver on a blade mast, catching a rotating laser's reference
    plane (Liebherr PR 724 Litronic product text: receivers on masts on the blade give the
    blade's elevation relative to the plane; line of sight needed). It reports the height of
    its reference point (the middle of its photodiode strip) above the plane."""

    receiver_point_in_arm_m: list[float] = field(default_factory=lambda: [3.25, 2.20])
    """The receiver's reference point [x, z] in the arm frame: on a mast on the blade's top rear
    edge, 2.8 m above the cutting edge (the blade is about 1.3 m high, the mast 1.5 m)."""
    plane_elevation_m: Optional[float] = None
    """World elevation of the laser plane at world x = transmitter_x_m (m). None: the plane
    start_height_m below the receiver's reference point at t = 0, as the operator sets up
    ("benching" the receiver with the blade on its reference)."""
    start_height_m: float = 0.0
    """With plane_elevation_m None: the receiver's height above the plane at t = 0 (m), within
    +-window_m / 2; the operator sets the mast so that the cut's depth stays on the strip
    (a cut 0.2 m deep fits a 229 mm strip from +0.1 m)."""
    plane_slope: float = 0.0
    """The plane's rise per metre along world x (dimensionless, in [-0.25, 0.25]: grade lasers
    slope up to about 25 %)."""
    transmitter_x_m: float = 0.0
    """World x of the transmitter's axis (m), where plane_elevation_m holds."""
    rate_hz: float = 10.0
    """Updates per second: one per revolution of the transmitter's head, 600 rpm, a usual
    rotation speed of grade lasers for machine control."""
    latency_s: float = 0.01
    """From the beam's sweep to the message on the bus (s): one 10 ms CAN cycle (modern
    receivers report over CAN, Wikipedia "Laser machine control")."""
    window_m: float = 0.229
    """Length of the photodiode strip (m): typically 9 in (Wikipedia "Laser machine control");
    the plane outside +-window_m / 2 of the reference point gives no measurement."""
    noise_m: float = 1.5e-3
    """Standard deviation of the height per update (m): the +-0.015 ft (4.6 mm) "on-grade" band
    of a receiver (US Army TM 5-6675-348-13&P) read as +-3 sigma (beam wobble, shimmer)."""
    resolution_m: float = 1.0e-3
    """Quantum of the reported height (m): proportional receivers report in millimetres.
    0: none."""
    blocked_s: list[list[float]] = field(default_factory=list)
    """Intervals [[start, end], ...] (s) when the beam is blocked (another machine, a spoil
    pile): no measurement, flagged."""

    def __post_init__(self):
        point = self.receiver_point_in_arm_m
        _require(len(point) == 2 and all(math.isfinite(v) for v in point),
                 "LaserReceiverParams.receiver_point_in_arm_m", "two finite numbers [x, z]",
                 point)
        _require(self.plane_elevation_m is None or math.isfinite(self.plane_elevation_m),
                 "LaserReceiverParams.plane_elevation_m", "a finite elevation (m) or null",
                 self.plane_elevation_m)
        _require(math.isfinite(self.start_height_m)
                 and abs(self.start_height_m) <= self.window_m / 2,
                 "LaserReceiverParams.start_height_m", "a height within +-window_m / 2 (m)",
                 self.start_height_m)
        _require(math.isfinite(self.plane_slope) and abs(self.plane_slope) <= 0.25,
                 "LaserReceiverParams.plane_slope", "a slope in [-0.25, 0.25]",
                 self.plane_slope)
        _require(math.isfinite(self.transmitter_x_m), "LaserReceiverParams.transmitter_x_m",
                 "a finite x (m)", self.transmitter_x_m)
        _check_period("LaserReceiverParams", self.rate_hz, self.latency_s)
        _positive(self, "window_m")
        _non_negative(self, "noise_m", "resolution_m")
        _check_intervals("LaserReceiverParams", "blocked_s", self.blocked_s)


@dataclass
class GnssParams:
    """RTK GNSS antennas and their machine receiver: each antenna's world [x, z] at rate_hz,
    latency_s late, with white noise plus a first-order Gauss-Markov part (carrier-phase
    multipath), and fix-loss intervals in which the receiver flags a float solution whose
    error is decimetres."""

    blade_antenna_in_arm_m: list[float] = field(default_factory=lambda: [3.05, 2.60])
    """A blade antenna's phase centre [x, z] in the arm frame: on a mast on the blade's top,
    3.2 m above the edge."""
    blade_antennas: int = 2
    """Antennas on blade masts, 1 or 2: two masts, one at each end of the blade, share this
    planar point (the model has no roll) and have independent errors."""
    cab_antenna_in_body_m: list[float] = field(default_factory=lambda: [-0.90, 3.30])
    """The cab antenna's phase centre [x, z] in the body frame (on the cab roof, "mastless"
    kits)."""
    rate_hz: float = 10.0
    """Positions per second: 10 Hz, within the 10-20 Hz machine control uses (Trimble MPS566:
    1-100 Hz)."""
    latency_s: float = 0.02
    """From the epoch to the position on the bus (s): Trimble MPS566, under 20 ms."""
    white_noise_m: list[float] = field(default_factory=lambda: [0.005, 0.008])
    """Standard deviation [x, z] of the epoch-to-epoch noise (m)."""
    multipath_m: list[float] = field(default_factory=lambda: [0.006, 0.012])
    """Stationary standard deviation [x, z] of the Gauss-Markov multipath (m). With the white
    part: 14 mm vertical, 8 mm horizontal, as a Leica GS12 (15 mm + 1 ppm vertical, 8 mm + 1
    ppm horizontal RMS) over a short baseline."""
    multipath_time_constant_s: float = 30.0
    """Correlation time of the multipath (s), in [1, 1000]: carrier multipath is correlated
    over 10-900 s (Joerger and Pervan's bounds, NAVIGATION)."""
    fix_loss_s: list[list[float]] = field(default_factory=list)
    """Intervals [[start, end], ...] (s) of a lost RTK fix (shading, a correction dropout)."""
    float_error_m: float = 0.3
    """Standard deviation of the float solution's error (m, drawn once per fix loss and
    antenna, per axis): decimetres."""

    def __post_init__(self):
        for name in ("blade_antenna_in_arm_m", "cab_antenna_in_body_m"):
            point = getattr(self, name)
            _require(len(point) == 2 and all(math.isfinite(v) for v in point),
                     f"GnssParams.{name}", "two finite numbers [x, z]", point)
        _require(self.blade_antennas in (1, 2), "GnssParams.blade_antennas", "1 or 2",
                 self.blade_antennas)
        _check_period("GnssParams", self.rate_hz, self.latency_s)
        for name in ("white_noise_m", "multipath_m"):
            values = getattr(self, name)
            _require(len(values) == 2 and all(math.isfinite(v) and v >= 0 for v in values),
                     f"GnssParams.{name}", "two finite values >= 0 [x, z] (m)", values)
        _require(math.isfinite(self.multipath_time_constant_s)
                 and 1.0 <= self.multipath_time_constant_s <= 1000.0,
                 "GnssParams.multipath_time_constant_s", "a time in [1, 1000] s",
                 self.multipath_time_constant_s)
        _check_intervals("GnssParams", "fix_loss_s", self.fix_loss_s)
        _non_negative(self, "float_error_m")


@dataclass
class AccelerometerParams:
    """The chassis IMU's free vertical acceleration: the world-frame acceleration its strapdown
    integration reports with gravity removed (Xsens's "free acceleration" output), sampled with
    the machine's other sensors (SensorParams.sample_period_s, the bus delay). A machine-control
    kit's estimator reads it with the world-frame sensors: a laser or GNSS fixes the body's
    elevation every 0.1 s, the accelerometer carries it (and its rate) between them. The chassis
    pitch and pitch rate are the same IMU's (BodySensorParams)."""

    noise_m_s2: float = 6.8e-3
    """Standard deviation per sample (m/s^2): 0.0068 m/s^2, Xsens's measurement of an MTi lying
    still at 100 Hz output ("RMS noise of accelerometers and gyroscopes", Xsens knowledge
    base; the MTi-300 datasheet's noise density is 60 ug/sqrt(Hz))."""
    bias_m_s2: float = 1.0e-3
    """Constant bias of the vertical channel (m/s^2): 0.1 mg, the residual of an installation
    calibration (the MTi-300's in-run bias stability is 15 ug, its turn-on bias larger)."""

    def __post_init__(self):
        _non_negative(self, "noise_m_s2")
        _require(math.isfinite(self.bias_m_s2) and abs(self.bias_m_s2) <= 0.5,
                 "AccelerometerParams.bias_m_s2", "a bias in [-0.5, 0.5] m/s^2",
                 self.bias_m_s2)


@dataclass
class EkfSettings:
    """The extended Kalman filter (`systems.estimator.BladeStateEkf`): its process noise and its
    priors. The measurement noise is the sensors' own settings (SensorParams, the laser's, the
    GNSS's): the filter is told what the datasheets say."""

    pitch_offset_prior_rad: float = 8.7e-4
    """Prior standard deviation of the chassis IMU's pitch offset (rad): the calibrated
    accuracy of +-0.05 deg (BodySensorParams.pitch_bias_rad)."""
    gyro_bias_prior_rad_s: float = 1.0e-4
    """Prior standard deviation of each gyro's bias (rad/s): twice the MTi-1's 10 deg/h in-run
    bias instability."""
    pitch_offset_walk_rad_sqrt_s: float = 1.0e-6
    """Random walk of the pitch offset (rad / sqrt(s)): the mounting settles slowly."""
    gyro_bias_walk_rad_s_sqrt_s: float = 1.0e-6
    """Random walk of each gyro's bias (rad/s / sqrt(s))."""
    accelerometer_bias_prior_m_s2: float = 2.0e-3
    """Prior standard deviation of the vertical accelerometer's bias (m/s^2): twice
    AccelerometerParams.bias_m_s2's default."""
    accelerometer_bias_walk_m_s2_sqrt_s: float = 1.0e-5
    """Random walk of the accelerometer's bias (m/s^2 / sqrt(s)): the MTi-300's 15 ug in-run
    bias stability reached in about 15 s."""
    reads_acceleration: bool = True
    """With a world-frame suite (and reads_body_elevation False), drive the body's elevation by
    the chassis IMU's vertical acceleration (AccelerometerParams) and estimate its bias; False:
    a constant-velocity model driven by white acceleration
    (body_acceleration_m_s2_sqrt_hz), which leaves the body's vertical rate to the 10 Hz
    world sensors (a rate error of about 20 mm/s with the laser)."""
    body_acceleration_m_s2_sqrt_hz: float = 0.05
    """White vertical acceleration of the body (m/s^2 / sqrt(Hz)): the constant-velocity model's
    process noise for the body's elevation. An acceleration A held over a sample h changes the
    rate by A h, which white noise of density q matches for q = A sqrt(h): the trench's 0.15
    m/s^2 at h = 10 ms is 0.015; three times that."""
    pitch_acceleration_rad_s2_sqrt_hz: float = 0.05
    """White pitch acceleration of the body (rad/s^2 / sqrt(Hz)): the trench's pitch rate
    reaches 0.05 rad/s in a quarter second (0.2 rad/s^2, q = 0.02); with a margin."""
    joint_acceleration_rad_s2_sqrt_hz: float = 0.1
    """White joint acceleration (rad/s^2 / sqrt(Hz)). The arm's gyro measures the rate every
    sample, so what this sets is the angle's growth within a sample, q^2 h^3 / 3, against the
    rectangle rule's (h^2 a / 2)^2 for an acceleration a: q = 0.1 matches a = 1 rad/s^2, the
    blade's accelerations under the valve. Larger trusts the angle sensor more than the
    gyro."""
    reads_body_elevation: bool = False
    """With a world-frame suite, also read the body's z and z rate as the machine delivers them
    (body_pose, body_velocity: exact unless sensors.body.position_noise_m), as imu_only does.
    An analysis case (a body whose elevation is known besides the kit): the default leaves the
    body's elevation to the world sensors."""
    gnss_horizontal: bool = False
    """Apply the GNSS antennas' horizontal positions too. The filter does not estimate the
    body's x, which it takes as read (exact by default): a known body x would let an antenna's
    x tell the pitch through its 3 m height, which a machine whose x comes from the same GNSS
    cannot. False: the antennas' elevations only."""
    float_solutions: bool = False
    """Apply the GNSS's float solutions, weighted by GnssParams.float_error_m. False (the
    default): skip them, as machine control stops trusting the antenna without its RTK fix: a
    0.3 m error weighted as 0.3 m still moves a mm-grade estimate by about 0.1 mm per epoch and
    antenna, 2 mm over a second of two antennas at 10 Hz, while the accelerometer carries the
    elevation through a second without them to a fraction of that."""
    gate_probability: float = 0.9999
    """World-frame measurements (laser, GNSS) whose Mahalanobis distance exceeds the
    chi-square quantile of this probability are rejected as outliers, in (0.9, 1)."""
    history_s: float = 0.2
    """How far back a late measurement may be applied (s): the filter keeps this much of its
    past (estimates, covariances, measurements) and re-propagates from a late measurement's
    time stamp. Longer than every world sensor's latency."""

    def __post_init__(self):
        _non_negative(self, "pitch_offset_prior_rad", "gyro_bias_prior_rad_s",
                      "pitch_offset_walk_rad_sqrt_s", "gyro_bias_walk_rad_s_sqrt_s",
                      "accelerometer_bias_prior_m_s2", "accelerometer_bias_walk_m_s2_sqrt_s")
        _positive(self, "body_acceleration_m_s2_sqrt_hz", "pitch_acceleration_rad_s2_sqrt_hz",
                  "joint_acceleration_rad_s2_sqrt_hz")
        _require(0.9 < self.gate_probability < 1.0, "EkfSettings.gate_probability",
                 "a probability in (0.9, 1)", self.gate_probability)
        _require(math.isfinite(self.history_s) and 0.0 < self.history_s <= 2.0,
                 "EkfSettings.history_s", "a duration in (0, 2] s", self.history_s)


@dataclass
class Sensing:
    """The machine-control kit of a scenario: its world-frame sensors and the estimator that
    reads them with the machine's own (SensorParams)."""

    suite: str = "imu_only"
    """"imu_only" (the machine's IMUs, joint sensor and pressure transmitters only: today's),
    or a "+"-joined combination of "laser", "gnss_blade", "gnss_cab" (e.g. "laser+gnss_cab").
    Any world sensor needs sensors.enabled."""
    estimator: str = "complementary"
    """"complementary": the joint angle and the pitch fused with their gyros
    (SensorParams.fusion, systems.measurement_filter; the default, unchanged), or "ekf": one
    extended Kalman filter over every sensor of the suite (needs sensors.enabled and the
    NMPC)."""
    laser: LaserReceiverParams = field(default_factory=LaserReceiverParams)
    gnss: GnssParams = field(default_factory=GnssParams)
    accelerometer: AccelerometerParams = field(default_factory=AccelerometerParams)
    """The chassis IMU's vertical acceleration, which the EKF reads with a world-frame suite
    (`reads_acceleration`)."""
    ekf: EkfSettings = field(default_factory=EkfSettings)

    def __post_init__(self):
        parts = self.parts()
        _require(self.suite == "imu_only" or (
            parts and all(p in SUITE_PARTS for p in parts) and len(set(parts)) == len(parts)),
            "Sensing.suite", "'imu_only' or a '+'-joined combination of distinct "
            + ", ".join(f"'{p}'" for p in SUITE_PARTS), self.suite)
        _require(self.estimator in ("complementary", "ekf"), "Sensing.estimator",
                 "'complementary' or 'ekf'", self.estimator)

    def parts(self) -> tuple[str, ...]:
        """The world-frame sensors of the suite (empty for "imu_only")."""
        return () if self.suite == "imu_only" else tuple(self.suite.split("+"))

    def has(self, part: str) -> bool:
        return part in self.parts()

    def reads_acceleration(self) -> bool:
        """Whether the EKF reads the chassis IMU's vertical acceleration (a world-frame suite,
        the body's elevation left to it, EkfSettings.reads_acceleration)."""
        return (self.estimator == "ekf" and bool(self.parts())
                and not self.ekf.reads_body_elevation and self.ekf.reads_acceleration)
