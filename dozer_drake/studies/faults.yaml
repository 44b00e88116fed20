# Every fault kind of issue 21 on the shipped NMPC scenarios (dozer_drake.fault_settings): one
# run per fault, each acting from t = 3 s (mid-run: the trench's body drives, the stationary
# scenario's reference comes down); "none" is the run without faults. The table's
# fault_outcome names what happened (analysis.faults.fault_outcome), fault_kinds what the
# controller flagged, fault_safe_s how long it held the valve centred, fault_resume_s how long
# after the fault cleared the world error last left 2 mm, fault_driver_centred_s when the
# machine's valve driver centred a command the controller still sent, fault_driver_plan_s when
# it first played a plan element past the first (a command message lost, late or refused).
#   dozer-drake sweep faults --out out/faults
# Deadline off: a rerun is bit for bit the same on a loaded machine.
name: faults
scenarios: [stationary, trench]
overrides:
  nmpc.timing.deadline_ms: .inf
variants:
  none: {}
  sensor_dropout: {faults: "[!SensorDropout {sensor: joint, start_s: 3.0, end_s: 3.5}]"}
  # A frozen reading is told from a still one by the sensors' noise: sensors on.
  sensor_freeze: {sensors.enabled: true,
                  faults: "[!SensorFreeze {sensor: joint, start_s: 3.0, end_s: 3.5}]"}
  sensor_nan: {faults: "[!SensorNan {sensor: pressures, start_s: 3.0, end_s: 3.5}]"}
  # Inside the joint's range: caught by the jump check, not the range check.
  sensor_spike: {faults: "[!SensorSpike {sensor: joint, start_s: 3.0, end_s: 3.1,
                                          magnitude: 0.05}]"}
  message_loss: {faults: "[!MessageLoss {channel: joint, start_s: 3.0, end_s: 4.0,
                                         probability: 0.5}]"}
  message_repeat: {faults: "[!MessageRepeat {channel: pressures, start_s: 3.0, end_s: 3.3}]"}
  message_delay: {faults: "[!MessageDelay {channel: joint, start_s: 3.0, end_s: 3.5,
                                           delay_s: 0.05}]"}
  message_corrupt: {faults: "[!MessageCorrupt {channel: body_pose, start_s: 3.0, end_s: 3.5,
                                               probability: 0.3, index: 1}]"}
  command_loss: {faults: "[!MessageLoss {channel: valve_command, start_s: 3.0, end_s: 4.0,
                                         probability: 0.5}]"}
  command_delay: {faults: "[!MessageDelay {channel: valve_command, start_s: 3.0, end_s: 3.5,
                                           delay_s: 0.12}]"}
  command_corrupt: {faults: "[!MessageCorrupt {channel: valve_command, start_s: 3.0,
                                               end_s: 3.2}]"}
  # Garbled inside [-1, 1]: no range check sees it, the message's checksum does.
  command_corrupt_in_range: {faults: "[!MessageCorrupt {channel: valve_command, start_s: 3.0,
                                                        end_s: 3.2, value: 0.9}]"}
  solver_failure: {faults: "[!SolverFailure {start_s: 3.0, end_s: 3.5}]"}
  controller_killed: {faults: "[!ProcessKill {process: controller, at_s: 3.0}]"}
  machine_killed: {faults: "[!ProcessKill {process: machine, at_s: 3.0}]"}
samples: 1
seed: 0
