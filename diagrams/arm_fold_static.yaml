# Beyond the paper (issue #17): a static target where reaching {C*} with the base where it
# stands would fold the arm into the base. Declared, with its geometry, before its first run.
# The vehicle stands 1.83 m ahead of the robot, its board toward it, the board hung low
# behind its rear bumper: {T} 0.40 m high, so that {C*} (Table I: 0.7 m in front, 0.1 m
# above) is 0.50 m high, 0.60 m ahead of the base's centre, 0.11 m in front of the
# chassis. The camera starts 1.2 m high straight above {C*}, looking down at {T} (0.70 m
# from {C*}; the board 1.06 m away, seen at 49 degrees). Every arm configuration that puts
# the camera at {C*} with the base at its start reaches 0.06 m into the chassis (inverse
# kinematics from 60 random starts); with the base backed off 0.4 m the arm clears it by
# 0.29 m. Robot-target contact is simulated. Schema: dt2c_drake/sim/scenario.py.
name: arm_fold_static
seed: 0
duration_s: 20.0
robot_target_contact: true
strategy: {servo: apvs, controller: dt2c}
robot:
  base_pose: [0.0, 0.0, 0.0]
  arm_q: [-0.40911, -1.58777, 0.95653, 1.52523, 1.30676, -0.31557]
  initial_perturbation: [0.05, 0.05, 0.02]
target:
  initial_pose: [1.83, 0.0, 0.0]
  waypoints: []
  board: [-0.53, 0.40]
camera_mode: rendered
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
