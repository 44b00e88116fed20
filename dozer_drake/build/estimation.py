"""The state estimator in the controller's diagram (`add_state_estimator`): the EKF of
`systems.estimator` with its model made from the scenario's sensor settings, reading every
sensor of the suite and standing in for the measured joint and body signals."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import DiagramBuilder

from dozer_drake.build.scenario_physics import controller_params
from dozer_drake.build.world_sensing import laser_plane_elevation
from dozer_drake.model import ekf
from dozer_drake.scenario import Scenario
from dozer_drake.systems.estimator import BladeStateEkf

ESTIMATOR = "state_estimator"
"""The EKF's name in the controller's diagram."""
INITIAL_ELEVATION_STD_M = 0.05
"""Prior standard deviation of the body's elevation and its rate (m, m/s) when no sensor of the
machine reads them directly (a world-frame suite): the first world measurements fix them."""
INITIAL_RATE_STD_M_S = 0.005
"""Prior standard deviation of the body's vertical rate (m/s) when the filter integrates the
vertical acceleration: the machine starts standing on its tracks (few mm/s at most), and with
the accelerometer carrying the rate, a wide prior would let the first laser readings' noise
into it."""


def ekf_model(scenario: Scenario) -> tuple[ekf.EkfModel, np.ndarray]:
    """The filter's model and prior covariance from the scenario's sensor settings:
    each measurement's variance is its sensor's noise (quantisation as q^2 / 12), the GNSS's
    its white and multipath parts together (the filter treats the multipath as white)."""
    sensors, sensing = scenario.sensors, scenario.sensing
    body, joint, settings = sensors.body, sensors.joint, sensing.ekf
    world_suite = bool(sensing.parts()) and not settings.reads_body_elevation
    angle_std = math.hypot(joint.angle_noise_rad, joint.angle_resolution_rad / math.sqrt(12))
    imu_std = {"z": None if world_suite else body.position_noise_m,
               "z_dot": None if world_suite else 0.0,
               "pitch": body.pitch_noise_rad, "pitch_rate": body.pitch_rate_noise_rad_s,
               "theta1": angle_std, "theta1_rate": joint.rate_noise_rad_s}
    world = []
    if sensing.has("laser"):
        laser = sensing.laser
        world.append(ekf.WorldSensorModel(
            "laser", "laser", tuple(laser.receiver_point_in_arm_m),
            (laser.noise_m**2 + laser.resolution_m**2 / 12 + ekf.VARIANCE_FLOOR,),
            plane=(laser_plane_elevation(scenario), laser.plane_slope, laser.transmitter_x_m)))
    gnss = sensing.gnss
    fixed = [w**2 + m**2 + ekf.VARIANCE_FLOOR for w, m in zip(gnss.white_noise_m,
                                                              gnss.multipath_m)]
    variance = tuple(fixed + [v + gnss.float_error_m**2 for v in fixed])
    if sensing.has("gnss_blade"):
        world.append(ekf.WorldSensorModel("gnss_blade", "gnss",
                                          tuple(gnss.blade_antenna_in_arm_m), variance,
                                          mount="arm", antennas=gnss.blade_antennas,
                                          horizontal=settings.gnss_horizontal,
                                          uses_float=settings.float_solutions))
    if sensing.has("gnss_cab"):
        world.append(ekf.WorldSensorModel("gnss_cab", "gnss",
                                          tuple(gnss.cab_antenna_in_body_m), variance,
                                          mount="body", antennas=1,
                                          horizontal=settings.gnss_horizontal,
                                          uses_float=settings.float_solutions))
    model = ekf.make_ekf_model(
        controller_params(scenario).arm, sensors.sample_period_s, imu_std, world,
        {"z": settings.body_acceleration_m_s2_sqrt_hz,
         "pitch": settings.pitch_acceleration_rad_s2_sqrt_hz,
         "theta1": settings.joint_acceleration_rad_s2_sqrt_hz},
        {"pitch_offset": settings.pitch_offset_walk_rad_sqrt_s,
         "gyro_bias": settings.gyro_bias_walk_rad_s_sqrt_s,
         "joint_gyro_bias": settings.gyro_bias_walk_rad_s_sqrt_s,
         "acceleration_bias": settings.accelerometer_bias_walk_m_s2_sqrt_s},
        settings.gate_probability, settings.history_s,
        sensing.accelerometer.noise_m_s2 if sensing.reads_acceleration() else None)
    elevation_std = INITIAL_ELEVATION_STD_M if world_suite else body.position_noise_m
    x0_std = np.array([elevation_std, body.pitch_noise_rad,
                       (INITIAL_RATE_STD_M_S if sensing.reads_acceleration()
                        else INITIAL_ELEVATION_STD_M) if world_suite else 0.0,
                       body.pitch_rate_noise_rad_s, settings.pitch_offset_prior_rad,
                       settings.gyro_bias_prior_rad_s, angle_std, joint.rate_noise_rad_s,
                       settings.gyro_bias_prior_rad_s, settings.accelerometer_bias_prior_m_s2])
    return model, ekf.measured_prior(np.maximum(x0_std, math.sqrt(ekf.VARIANCE_FLOOR)))


def add_state_estimator(builder: DiagramBuilder, scenario: Scenario, inputs) -> BladeStateEkf:
    """The EKF ("state_estimator") on the controller's inputs (`build.controller._Inputs`): it
    reads joint, body_pose, body_velocity, the suite's world sensors and (when its model reads
    it) the vertical acceleration, and every later reader of joint, body_pose and body_velocity
    reads its estimate instead."""
    model, P0 = ekf_model(scenario)
    estimator = builder.AddNamedSystem(ESTIMATOR, BladeStateEkf(
        model, P0, scenario.measurement_delay_steps()))
    read = ("joint", "body_pose", "body_velocity") + tuple(s.name for s in model.world)
    for name in read + (("vertical_acceleration",) if model.reads_acceleration else ()):
        inputs.connect(name, estimator.GetInputPort(name))
    for name in ("joint", "body_pose", "body_velocity"):
        inputs.replace(name, estimator.GetOutputPort(name))
    builder.ExportOutput(estimator.GetOutputPort("state"), "estimator_state")
    builder.ExportOutput(estimator.GetOutputPort("covariance"), "estimator_covariance")
    return estimator
