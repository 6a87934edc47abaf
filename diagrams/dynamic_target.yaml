# The paper's dynamic-target experiment (Sec. VI-B, Table IV, Figs. 4-5).
# The robot starts at the origin with the camera looking along +x; the target vehicle stands
# 4.75 m ({C} to {C*}) ahead with its marker board facing the robot, holds for 6 s, then
# drives a 10 m path that turns it by 100 degrees to the left (cubic timing law over 10 s:
# peak speed 1.5 m/s), so that {C*} rotates a lot about the world z axis.
# Schema: dt2c_drake/sim/scenario.py. Checked against the paper's figures in tests/test_scenario.py.
# The arm starts from a home pose a robot operator would set (whole degrees, as a teach
# pendant shows them: -19, -82, 55, 30, 71, -1): the camera 1.2 m above the ground, 0.8 m
# ahead of the base, its image rows level and its optical axis pitched 2.8 degrees down,
# through the dynamic scenario's target centre {T} (0.95 m high) at the start. The target
# stands where the paper's initial distance {C} to {C*} holds from that camera.
name: dynamic_target
seed: 0
duration_s: 30.0
strategy: {servo: apvs, controller: dt2c}
robot:
  base_pose: [0.0, 0.0, 0.0]
  arm_q: [-0.33161, -1.43117, 0.95993, 0.5236, 1.23918, -0.01745]
  initial_perturbation: [0.05, 0.05, 0.02]
target:
  initial_pose: [6.706, 0.0, 0.0]
  waypoints: [[9.783, 0.0], [12.033, 1.23], [12.853, 3.59], [12.653, 5.33]]
  hold_s: 6.0
  duration_s: 10.0
camera_mode: rendered      # or projected; camera, detector, projected: see dt2c_drake/data/vision.yaml
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
