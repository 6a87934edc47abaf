# The paper's static-target experiment (Sec. VI-A, Fig. 3).
# The target vehicle stands still 4.1 m ({C} to {C*}) from the camera, 1.6 m to the left,
# turned by 30 degrees, so that reaching {C*} needs the camera to turn as well.
# Schema: dt2c_drake/sim/scenario.py. Checked against the paper's figures in tests/test_scenario.py.
# The arm starts from a home pose a robot operator would set (whole degrees, as a teach
# pendant shows them: -19, -82, 55, 30, 71, -1): the camera 1.2 m above the ground, 0.8 m
# ahead of the base, its image rows level and its optical axis pitched 2.8 degrees down,
# through the dynamic scenario's target centre {T} (0.95 m high) at the start. The target
# stands where the paper's initial distance {C} to {C*} holds from that camera.
name: static_target
seed: 0
duration_s: 30.0
strategy: {servo: apvs, controller: dt2c}
robot:
  base_pose: [0.0, 0.0, 0.0]
  arm_q: [-0.33161, -1.43117, 0.95993, 0.5236, 1.23918, -0.01745]
  initial_perturbation: [0.05, 0.05, 0.02]
target:
  initial_pose: [5.762, 1.6, 0.5236]
  waypoints: []
camera_mode: rendered      # or projected; camera, detector, projected: see dt2c_drake/data/vision.yaml
camera: {width: 848, height: 480, fov_x_deg: 90.0, rate_hz: 30.0}
