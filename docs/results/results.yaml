# The committed benchmark results and the Markdown tables made from them by `dt2c tables`
# (dt2c_drake/analysis/tables.py; tests/test_tables.py fails when a table is stale).
#
# results: NAME -> the command that wrote docs/results/NAME/results.json. The file is the
#   results.json of the command's --out folder, copied as it is; its `overrides` must be the
#   command's --set, in order, and each strategy must have --runs runs.
# blocks: NAME -> the table between <!-- results:NAME --> and <!-- /results:NAME --> in each
#   of `files`: kind table_iv (Table IV: RMSE to the settling time), whole_run (the
#   whole-run RMSE, Table IV's layout), settling_times, or comparison (`dt2c compare`'s
#   table, a row per labelled result and strategy; label: default the result's name).

results:
  # The headline results (README) and the comparison's defaults rows.
  dynamic_projected:
    command: >-
      dt2c benchmark dynamic_target --strategies all --runs 5 --jobs 2 --camera projected
      --out out/ab/defaults
  static_projected:
    command: >-
      dt2c benchmark static_target --strategies all --runs 5 --jobs 2 --camera projected
      --out out/ab/static_defaults
  dynamic_rendered:
    command: >-
      dt2c benchmark dynamic_target --strategies all --runs 5 --jobs 2
      --out out/rendered_defaults
  static_rendered:
    command: >-
      dt2c benchmark static_target --strategies all --runs 5 --jobs 2
      --out out/rendered_static_defaults

  # docs/comparison.md, Section 1: one choice (or a named combination) reverted.
  dynamic_slack_box:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set whole_body.reference_scaling=slack_box --out out/ab/slack_box
  dynamic_hold_fov:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set loss_policy=hold_fov --out out/ab/hold_fov
  dynamic_slack_box_hold_fov:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set whole_body.reference_scaling=slack_box --set loss_policy=hold_fov
      --out out/ab/slack_box_hold_fov
  dynamic_board:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set detector.method=board --out out/ab/board
  dynamic_hmc_public_code:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set whole_body.hmc_form=public_code --out out/ab/hmc_public_code
  dynamic_level_home:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set "robot.arm_q=[-0.27, -1.356, 1.402, -0.046, 1.301, 0.0]"
      --set "target.initial_pose=[6.783, 0.0, 0.0]"
      --set "target.waypoints=[[9.86, 0.0], [12.11, 1.23], [12.93, 3.59], [12.73, 5.33]]"
      --out out/ab/level_home
  dynamic_no_latency:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set detector.latency_s=0.0 --out out/ab/no_latency
  dynamic_no_base_limits:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set robot.base_acceleration_limits=false --out out/ab/no_base_limits
  dynamic_limits_90deg_10px:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set projected.max_view_angle_deg=90 --set projected.min_marker_side_px=10
      --out out/ab/limits_90deg_10px
  dynamic_all_reverted:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set whole_body.reference_scaling=slack_box --set loss_policy=hold_fov
      --set detector.method=board
      --set "robot.arm_q=[-0.27, -1.356, 1.402, -0.046, 1.301, 0.0]"
      --set "target.initial_pose=[6.783, 0.0, 0.0]"
      --set "target.waypoints=[[9.86, 0.0], [12.11, 1.23], [12.93, 3.59], [12.73, 5.33]]"
      --set detector.latency_s=0.0 --set robot.base_acceleration_limits=false
      --set projected.max_view_angle_deg=90 --set projected.min_marker_side_px=10
      --out out/ab/all_reverted
  dynamic_slack_box_hmc_public_code:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set whole_body.reference_scaling=slack_box --set whole_body.hmc_form=public_code
      --out out/ab/slack_box_hmc_public_code
  dynamic_hold_fov_hmc_public_code:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set loss_policy=hold_fov --set whole_body.hmc_form=public_code
      --out out/ab/hold_fov_hmc_public_code

  # docs/comparison.md, the static target.
  static_slack_box:
    command: >-
      dt2c benchmark static_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set whole_body.reference_scaling=slack_box --out out/ab/static_slack_box
  static_hmc_public_code:
    command: >-
      dt2c benchmark static_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set whole_body.hmc_form=public_code --out out/ab/static_hmc_public_code
  static_all_reverted:
    command: >-
      dt2c benchmark static_target --strategies apvs+dt2c,avs+dt2c,apvs+hmc,avs+hmc
      --runs 5 --jobs 2 --camera projected
      --set whole_body.reference_scaling=slack_box --set loss_policy=hold_fov
      --set detector.method=board
      --set "robot.arm_q=[-0.27, -1.356, 1.402, -0.046, 1.301, 0.0]"
      --set "target.initial_pose=[5.841, 1.6, 0.5236]"
      --set detector.latency_s=0.0 --set robot.base_acceleration_limits=false
      --set projected.max_view_angle_deg=90 --set projected.min_marker_side_px=10
      --out out/ab/static_all_reverted

  # docs/ipvs.md: APVS against IPVS (the paper's future work), the declared grid.
  ipvs_dynamic:
    command: >-
      dt2c benchmark dynamic_target
      --strategies apvs+dt2c,apvs+hmc,apvs+vdt2c,ipvs+dt2c,ipvs+hmc,ipvs+vdt2c
      --runs 5 --jobs 2 --camera projected --out out/ipvs/benchmark_dynamic
  ipvs_static:
    command: >-
      dt2c benchmark static_target
      --strategies apvs+dt2c,apvs+hmc,apvs+vdt2c,ipvs+dt2c,ipvs+hmc,ipvs+vdt2c
      --runs 5 --jobs 2 --camera projected --out out/ipvs/benchmark_static
  ipvs_dynamic_rendered:
    command: >-
      dt2c benchmark dynamic_target --strategies apvs+hmc,apvs+vdt2c,ipvs+hmc,ipvs+vdt2c
      --runs 5 --jobs 2 --out out/ipvs/benchmark_dynamic_rendered

blocks:
  dynamic_projected:
    kind: table_iv
    files: [README.md]
    results: [{result: dynamic_projected}]
  static_projected:
    kind: table_iv
    files: [README.md]
    results: [{result: static_projected}]
  dynamic_rendered:
    kind: table_iv
    files: [README.md]
    results: [{result: dynamic_rendered}]
  static_rendered:
    kind: table_iv
    files: [README.md]
    results: [{result: static_rendered}]
  comparison_dynamic:
    kind: comparison
    files: [docs/comparison.md]
    results:
      - {label: defaults, result: dynamic_projected}
      - {label: slack_box, result: dynamic_slack_box}
      - {label: hold_fov, result: dynamic_hold_fov}
      - {label: slack_box+hold_fov, result: dynamic_slack_box_hold_fov}
      - {label: board, result: dynamic_board}
      - {label: hmc_public_code, result: dynamic_hmc_public_code}
      - {label: level_home, result: dynamic_level_home}
      - {label: no_latency, result: dynamic_no_latency}
      - {label: no_base_limits, result: dynamic_no_base_limits}
      - {label: limits_90deg_10px, result: dynamic_limits_90deg_10px}
      - {label: all_reverted, result: dynamic_all_reverted}
      - {label: slack_box+hmc_public_code, result: dynamic_slack_box_hmc_public_code}
      - {label: hold_fov+hmc_public_code, result: dynamic_hold_fov_hmc_public_code}
  comparison_static:
    kind: comparison
    files: [docs/comparison.md]
    results:
      - {label: defaults, result: static_projected}
      - {label: slack_box, result: static_slack_box}
      - {label: hmc_public_code, result: static_hmc_public_code}
      - {label: all_reverted, result: static_all_reverted}
  ipvs_dynamic:
    kind: table_iv
    files: [docs/ipvs.md]
    results: [{result: ipvs_dynamic}]
  ipvs_static:
    kind: table_iv
    files: [docs/ipvs.md]
    results: [{result: ipvs_static}]
  ipvs_dynamic_rendered:
    kind: table_iv
    files: [docs/ipvs.md]
    results: [{result: ipvs_dynamic_rendered}]
