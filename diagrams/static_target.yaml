# The paper's static-target experiment (Sec. VI-A, Fig. 3).
# The target vehicle stands still 4.1 m ({C} to {C*}) from the camera, 1.6 m to the left,
# turned by 30 degrees, so that reaching {C*} needs the camera to turn as well.
# Schema: dt2c_drake/scenario.py. Checked against the paper's figures in tests/test_scenario.py.
name: static_target
seed: 0
duration_s: 30.0
strategy: {servo: apvs, controller: dt2c}
robot:
  base_pose: [0.0, 0.0, 0.0]
  arm_q: [-0.27, -1.356, 1.402, -0.046, 1.301, 0.0]
  initial_perturbation: [0.05, 0.05, 0.02]
target:
  initial_pose: [5.841, 1.6, 0.5236]
  waypoints: []
camera_mode: rendered      # or projected; camera, detector, projected: see dt2c_drake/data/vision.yaml
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
