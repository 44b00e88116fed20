"""The machine-control kit's world-frame sensors in the machine's diagram (`add_world_sensors`),
from the scenario's `sensing.suite`."""

from __future__ import annotations

from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.primitives import MatrixGain

from dozer_drake.build.scenario_physics import initial_conditions
from dozer_drake.model import measurements
from dozer_drake.scenario import Scenario
from dozer_drake.systems.sensors import SampledSensor
from dozer_drake.systems.world_sensors import WORLD_STREAMS, GnssReceiver, LaserReceiver

WORLD_SIGNALS = ("laser", "gnss_blade", "gnss_cab", "vertical_acceleration")
"""The machine's world-sensor outputs, each present when the suite names it
("vertical_acceleration": when the EKF reads it, `Sensing.reads_acceleration`)."""
ACCELEROMETER = "vertical_acceleration_sensor"
"""The chassis IMU's vertical accelerometer in the machine's diagram (a SampledSensor)."""


def laser_plane_elevation(scenario: Scenario) -> float:
    """The laser plane's elevation at the transmitter (m): the scenario's, or the plane
    start_height_m below the receiver's reference point at t = 0
    (LaserReceiverParams.plane_elevation_m None)."""
    laser = scenario.sensing.laser
    if laser.plane_elevation_m is not None:
        return float(laser.plane_elevation_m)
    initial = initial_conditions(scenario)
    return float(measurements.laser_height(
        scenario.plant.arm, laser.receiver_point_in_arm_m,
        (0.0, laser.plane_slope, laser.transmitter_x_m), initial.body_pose,
        initial.theta1_rad)) - laser.start_height_m


def add_world_sensors(builder: DiagramBuilder, scenario: Scenario, body_pose: OutputPort,
                      joint_state: OutputPort, body_acceleration: OutputPort
                      ) -> dict[str, OutputPort]:
    """The suite's sensors ("laser_receiver", "gnss_blade_receiver", "gnss_cab_receiver") on
    the plant's true body pose and joint state, and the chassis IMU's vertical accelerometer
    (`ACCELEROMETER`, on the body's true [x_ddot, z_ddot, pitch_ddot]) when the EKF reads it;
    their message ports by `WORLD_SIGNALS` name."""
    sensing, seed, arm = scenario.sensing, scenario.sensors.seed, scenario.plant.arm
    systems = {}
    if sensing.has("laser"):
        systems["laser"] = LaserReceiver(sensing.laser, arm, laser_plane_elevation(scenario),
                                         seed)
    if sensing.has("gnss_blade"):
        systems["gnss_blade"] = GnssReceiver(sensing.gnss, arm, "arm",
                                             sensing.gnss.blade_antennas, seed)
    if sensing.has("gnss_cab"):
        systems["gnss_cab"] = GnssReceiver(sensing.gnss, arm, "body", 1, seed)
    ports = {}
    for name, system in systems.items():
        builder.AddNamedSystem(f"{name}_receiver", system)
        builder.Connect(body_pose, system.GetInputPort("body_pose"))
        builder.Connect(joint_state, system.GetInputPort("joint_state"))
        ports[name] = system.get_output_port()
    if sensing.reads_acceleration():
        accelerometer = sensing.accelerometer
        vertical = builder.AddNamedSystem("vertical_acceleration_true",
                                          MatrixGain([[0.0, 1.0, 0.0]]))
        sensor = builder.AddNamedSystem(ACCELEROMETER, SampledSensor(
            1, scenario.sensors.sample_period_s, accelerometer.noise_m_s2,
            bias=[accelerometer.bias_m_s2], delay_steps=scenario.measurement_delay_steps(),
            seed=seed, stream=WORLD_STREAMS["vertical_acceleration"]))
        builder.Connect(body_acceleration, vertical.get_input_port())
        builder.Connect(vertical.get_output_port(), sensor.get_input_port())
        ports["vertical_acceleration"] = sensor.get_output_port()
    return ports
