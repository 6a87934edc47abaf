# The one place every number of the paper lives (Tedrake-style typed YAML, loaded into the
# dataclasses of dt2c_drake/params.py with pydrake's yaml_load_typed).
# Source: the DT2C paper (Sec. IV-VI, Tables II-III) with the readings adopted by the team
# where its text is ambiguous; see ../shared/reference/paper_parameters.yaml for the reasons.

frames:
  # {C*} relative to {T} (Sec. VI): T_R_Cstar = diag(1, -1, -1), T_t_Cstar in metres.
  T_R_Cstar: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
  T_t_Cstar: [0.0, 0.1, 0.7]

robot:                        # the paper's robot (Sec. VI): published data its text does not give
  # The RB-KAIROS+ base controller's limits on its Cartesian command, as Robotnik's own
  # simulation configures its RBKairosController (RobotnikAutomation/robotnik_simulation,
  # common/robotnik_simulation_robots/rbkairos/control/rbkairos_plus_ros2_control.yaml:
  # linear x, y acceleration max 1.5, min -3.0 m/s^2; angular z +-7.5 rad/s^2). Reading: 1.5
  # while the speed grows, 3.0 while it falls. (Its velocity limits, 1 m/s and 1.5 rad/s,
  # are wider than or equal to Table III's kappa.)
  base_acceleration_limits:
    linear_acceleration: 1.5
    linear_deceleration: 3.0
    yaw_acceleration: 7.5
  # Ours: the robot-side watchdog on the velocity command (dt2c_drake.sim.plant). A command
  # older than timeout_s is stale: MoveIt Servo's default incoming_command_timeout, 0.1 s
  # (moveit/moveit2, moveit_ros/moveit_servo/config/servo_parameters.yaml: "Stop servoing if
  # X seconds elapse without a new command"). The base then brakes at its deceleration limits
  # above (yaw: yaw_acceleration), the arm's joints at arm_deceleration: ur_rtde's default
  # for stopping speedj, speedStop(a = 10.0), "for speedJ [rad/s^2] and rate of deceleration
  # of leading axis" (SDU Robotics' ur_rtde, include/ur_rtde/rtde_control_interface.h).
  # Reading: each joint brakes at that rate on its own (a bound on the leading axis's rate
  # bounds every joint's).
  command_watchdog:
    timeout_s: 0.1
    arm_deceleration: 10.0
  # Ours: the errors of the base's odometry (dt2c_drake.sim.odometry), which IPVS uses to put
  # its measurements in {W}. Of the order of a mecanum base's wheel odometry with a gyro for
  # the yaw: a few per cent of scale error, larger sideways (the rollers slip), a MEMS gyro's
  # uncompensated bias of 0.2 deg/s, and random walks of 1 cm and 0.3 deg in a second.
  odometry:
    scale_error: [0.02, 0.04]
    yaw_rate_bias: 0.0035
    translation_noise_density: 0.01
    yaw_noise_density: 0.005

whole_body_qp:                # Table III, eqs. (1)-(7)
  M: 1.0e3
  mu: 1.0e-6
  eta: 0.1
  rho_s: 0.1                  # rad
  rho_i: 0.9                  # rad (printed rho_l in Table III)
  w_b: 0.075
  w_a: 0.01
  k_sigma: 50.0
  d0: 0.75                    # m
  w_fov: 0.5
  w_eps: 0.05
  k_fov: 0.8
  # Reading: Table III prints 14 entries for 15 variables; all six arm joints get 0.5 rad/s.
  kappa_plus: [1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5]
  kappa_minus: [-1.0, -1.0, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -1.0, -1.0, -1.0, -0.5, -0.5, -0.5]
  # Reading: floor of g(e) = M (1 - sigma(||e||)) so that W stays positive definite.
  g_floor: 1.0e-3
  # Ours: ProxQP settings for both controllers: tolerance on the residuals; tolerance of the
  # primal-infeasibility test (ProxQP's default 1e-4 reports feasible warm-started problems
  # as infeasible, measured); iteration cap.
  qp_eps_abs: 1.0e-6
  qp_eps_primal_inf: 1.0e-10
  qp_max_iter: 200
  # Ours: ProxQP's cap on the inner (semi-smooth Newton) iterations of each outer iteration
  # (its default: 1500). Solves take a few per outer iteration; the cap keeps a warm start
  # far from its optimum (after the collision dampers' rows change) from spending the
  # default in one (docs/performance.md, "ProxQP's inner iterations").
  qp_max_iter_in: 50
  # Ours: the linear program that finds the largest factor of an unreachable reference the
  # bounds allow (reference_scaling "exact", dt2c_drake.control.wholebody). It is feasible whenever
  # qdot = 0 is (alpha = 0): its infeasibility tests are off (0), for they fired on feasible
  # programs (a sixth of them at ProxQP's default 1e-4, 1 in 4500 random ones at 1e-12);
  # with these it agrees with HiGHS's simplex to 1e-8 (measured, tests).
  scale_lp_eps_abs: 1.0e-9
  scale_lp_eps_infeasible: 0.0
  scale_lp_max_iter: 1000
  scale_lp_regularization: 1.0e-9
  scale_lp_certificate: 1.0e-7    # a duality gap above this: solved again from a cold start
  # Each LP is first solved from the vertex of its last optimum's active set, taken where
  # its optimality conditions hold to this tolerance, after at most this many simplex
  # pivots (control/active_set_lp.py); else by ProxQP. The cap covers the fastest-rate
  # LPs of a target closing in (docs/performance.md, "The LPs from their last optimum").
  scale_lp_vertex_tolerance: 1.0e-9
  scale_lp_vertex_max_pivots: 16
  # The largest factor is backed off by this fraction of it: at the factor itself the QP's
  # feasible set is a single face of its box, where ProxQP's infeasibility test fires
  # (measured: 1e-6 fails on two of three references at 4.5 m; 1e-4 never converges with
  # every arm joint near a limit, 1e-3 in 16 iterations).
  scale_margin: 1.0e-2
  # Ours: a velocity damper the joints' box cannot meet (vDT²C's, or a collision damper whose
  # fastest rate under (1b)-(1d) was not found) is eased to this fraction of the fastest
  # rate the box allows along its row, so that the row alone is satisfiable with room to
  # spare (control/detectability.py, eased).
  damper_easing: 0.5

hmc:                          # the baseline as its public implementation has it
  w_arm: 0.01                 # arm weight
  w_base: 0.01                # divided by e (L1 translational error)
  w_slack: 1.0                # divided by e
  k_eps: 0.5                  # base-alignment term on the yaw joint
  eta: 1.0                    # damper gain
  rho_s: 0.1
  rho_i: 0.9
  slack_bound: 10.0
  e_floor: 1.0e-3             # keeps 1/e finite at the goal
  # hmc_form public_code only: after the solve the example scales qdot by
  # rescale_far_gain / e when e > rescale_far_m, else by rescale_near_factor.
  rescale_far_m: 0.5
  rescale_far_gain: 0.7
  rescale_near_factor: 1.4

vdt2c:                        # ours, not the paper's: vDT2C's detectability task (docs/vdt2c.md)
  # Set from the geometry, not fitted to any run's outcome. The dampers (V3)
  # have the form of the paper's joint dampers (3): the viewing angle may approach the
  # detector's limit (vision.yaml, projected.max_view_angle_deg) freely until 25 degrees
  # from it and is driven back within 5 degrees of it; {T}'s image angles likewise 15 and 5
  # degrees from the image's half fields of view. At eta = 1 rad/s the board may turn at
  # most 1 rad/s by the robot's motion at the influence distance (the target's own turns
  # are of that order: 1.5 m/s on a 1.5 m radius).
  eta: 1.0
  rho_i: 0.436332             # 25 degrees
  rho_s: 0.087266             # 5 degrees
  image_rho_i: 0.261799       # 15 degrees
  image_rho_s: 0.087266       # 5 degrees
  # The soft term (V4) on the camera's velocity across the line of sight: at the limit its
  # weight is the paper's slack weight M, so that the detectability task and the pose
  # reference split the sideways motion evenly there; it is half-active 25 degrees before
  # the limit and about 3 % active 10 degrees before that (k_view_sigma 20 per rad).
  w_view: 1.0e3
  k_view_sigma: 20.0
  k_view: 1.0

collision:                    # ours, the paper's future work: NEO's dampers (control/collision.py)
  # -d_dot <= xi (d - d_s) / (d_i - d_s) while d < d_i (Haviland and Corke, RA-L 2021), with
  # the values of NEO's own example (robotics-toolbox-python, examples/neo.py:
  # link_collision_damper(..., 0.3, 0.05, 1.0)): influence 0.3 m, stop 0.05 m, gain 1 m/s.
  # At most max_rows pairs, the closest, get a row (the QP's size is fixed).
  xi: 1.0
  d_i: 0.3
  d_s: 0.05
  max_rows: 6
  # Ours: a target closing in is damped at its distance this much later, the base drives'
  # first-order lag (sim/plant.py, DriveGains: tau 0.1 s).
  look_ahead_s: 0.1
  # Once the servo has lost the target and stops the robot (loss_policy stop, or recover's
  # end), the dampers stay on against the vehicle carried on from its last estimated pose
  # along its heading, accelerating (control/controller.py, carried_target), for this long,
  # then held: as long as the recovery's search (pbvs.recovery.search_s), after which a lost
  # target is given up.
  guard_horizon_s: 5.0

pbvs:                         # Table II, eqs. (8), (14)
  k_l: {a_l: 3.0, b_l: 2.0, c_l: 0.1, k_l_max: 0.7, a_h: 2.4, b_h: 0.03}
  k_fl: {t_min: 0.08, t_low: 0.1, t_high: 1.0, t_max: 1.1,
         v_min: 0.01, v_low: 0.02, v_high: 1.0, v_max: 1.1, k_fl_max: 0.5}
  k_o: {a_o: 2.0, b_o: 0.5, c_o: 0.1, k_o_max: 1.0}
  lost_timeout_s: 0.25        # ours: no valid measurement for longer -> zero command
  # Ours: loss_policy "recover" (dt2c_drake.control.recovery). After lost_timeout_s the servo
  # coasts on the Kalman prediction for coast_s (0.75 s in all, inside the predictor's 1 s
  # horizon cap, kalman.reset_timeout_s), then turns the camera toward the predicted target
  # for at most search_s (a half turn at k_o's 1 rad/s cap takes about 3 s), then stops.
  recovery: {coast_s: 0.5, search_s: 5.0}

kalman:                       # Sec. V, eqs. (9)-(13)
  r: 0.0075                   # R = r I3
  a_s: 49.0                   # zeta_i = a_s |(C_t_C*)_i| + b_s
  b_s: 0.01
  p0_velocity_std: 1.0        # ours: m/s, initial velocity std (position starts at r)
  p0_acceleration_std: 2.0    # ours: m/s^2, initial acceleration std
  reset_timeout_s: 1.0        # ours: a measurement gap longer than this restarts the filter

ipvs:                         # ours, the paper's future work: IMM of the target (estimation/imm.py)
  # CV and CT on [x, y, psi, v, omega] of the vehicle's frame in {W}. Process noise: the
  # vehicle's longitudinal acceleration (the paper's path: up to 0.6 m/s^2; the study's: 1.4),
  # a CV heading that wanders slowly, a CT turn rate that changes within a second (the
  # study's 0.5 m arcs at 2 m/s turn at 4 rad/s).
  acceleration_std: 1.0
  cv_heading_rate_std: 0.05
  ct_yaw_acceleration_std: 3.0
  # The odometry's frame {O} drifts against {W} (robot.odometry): a vehicle at rest in {W}
  # moves in {O}, also sideways to its heading, which neither model can do otherwise. Its
  # speed: the scale error times the base's speed (4 % of 1 m/s, Table III's kappa) plus the
  # gyro's bias times the board's range (0.0035 rad/s at 2 m): 0.05 m/s.
  frame_drift_std: 0.05
  sojourn_s: [3.0, 2.0]         # mean time in CV, in CT
  # Measurement noise from the vision's closed-loop errors (dt2c_drake/data/vision.yaml,
  # detector: 0.7-1.4 % of the distance and 0.3-1.1 deg median, p95 about 3 x that).
  position_std_base_m: 0.005
  position_std_per_m: 0.02
  heading_std_base_rad: 0.02
  heading_std_per_m: 0.01
  p0_speed_std: 1.0             # m/s, the vehicle's speed unknown at the first measurement
  p0_turn_rate_std: 1.0         # rad/s
  gate_chi2: 16.27              # chi-square, 3 degrees of freedom, 0.999
  gate_max_rejections: 5        # in a row (1/6 s at 30 Hz): then restart from the next one
  z_window: 30                  # measurements: the board's height (flat ground)

vision:                       # Sec. III
  no_filter_below_m: 2.5      # the distance-dependent low-pass is off below this distance

experiments:                  # Sec. VI
  qp_rate_hz: 500.0
  static_initial_distance_m: 4.1
  dynamic_initial_distance_m: 4.75
  dynamic_hold_s: 6.0
  dynamic_duration_s: 10.0
  dynamic_peak_speed_mps: 1.5
  settling_tolerance_position_m: 0.005
  settling_tolerance_angle_deg: 2.0
  runs_per_strategy: 5
  # Ours, not the paper's: the issue's success criterion. A run succeeds if the target is never
  # undetected for longer than success_lost_max_s and, at the final sample, e_p* <
  # success_position_m and |yaw error| < success_yaw_deg.
  success_lost_max_s: 1.0
  success_position_m: 0.05
  success_yaw_deg: 5.0
