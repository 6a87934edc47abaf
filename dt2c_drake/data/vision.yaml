# Vision tuning (dt2c_drake.perception, dt2c_drake.sim.camera): OUR values, not the paper's.
# The paper (Sec. III) gives the pipeline and one number, "no filtering below 2.5 m", which
# lives in paper_parameters.yaml (vision.no_filter_below_m). Figures quoted below are from
# `python -m dt2c_drake.bench.vision` on this machine (see its docstring).
camera:
  # D455 colour stream (90 deg horizontal FoV) in its 848 x 480 mode. Measured: all 4
  # markers in every frame up to 7 m straight on (14 px markers at 6 m); at 6 m and 45 deg
  # 2.2-2.8 of 4 on average, none in about 5 % of frames (4.75 m and 45 deg: >= 2 always).
  # One VTK render: 12-17 ms median on a quiet machine, 20-25 ms with another simulation on
  # the second core; detection 3-4 ms. 640 x 400 renders in ~9-14 ms but sees 1.4 of 4
  # markers at 6 m (none in some frames); 1024 x 576 sees 3.8 of 4 at 6 m / 45 deg for
  # ~30 ms; 1280 x 800 ~45 ms.
  width: 848
  height: 480
  fov_x_deg: 90.0
  rate_hz: 30.0
  near_m: 0.05
  far_m: 30.0
  # Rendered camera: Gaussian sensor noise, in grey levels (a D455's colour stream in good
  # light shows a few levels); seeded by the scenario's seed, so seeded runs differ.
  noise_sigma: 2.0
  # Drake's renderer: "vtk" (RenderEngineVtk on EGL: headless, no X display) or "gl"
  # (RenderEngineGl: needs an X display, e.g. Xvfb). The same pixel convention; GL's edges
  # are aliased (accuracy: camera.py, docs/renderers.md "Accuracy: VTK against GL"). On
  # this machine's software rasteriser a whole frame costs about 17 ms in the loop with VTK
  # (its colour pipeline runs a full-screen FXAA pass) and about 7 ms with GL (llvmpipe's
  # two threads); with the detector's region of interest both run the scenarios about as
  # fast. The reference tables use VTK.
  renderer: vtk
detector:
  # "markers": one pose per marker (IPPE square), each smoothed by its moving average, fused
  # at {T} (the paper's Sec. III, the default); "board": one solvePnP on all visible
  # corners, 2-5x more accurate on our renders. See MarkerPoseEstimator for the measured
  # comparison and docs/comparison.md for what it changes in Table IV.
  method: markers
  # "edges": ArUco's corners refined by fitting lines to the marker's outer edges;
  # "subpix": OpenCV's cornerSubPix (biased ~0.5 px inwards on the rendered markers).
  corner_refinement: edges
  # Noise against reactivity (Sec. III), measured in the closed loop (dynamic_target, APVS +
  # DT2C, projected camera, 16 s; errors of X_CT against the truth at the capture time,
  # median / p95): window 3, far gain 0.3: 1.43 / 3.25 % of the distance and 0.53 / 1.25 deg
  # below 2.5 m (the filter's lag while the camera moves), 1.15 / 3.86 % and 1.10 / 5.81 deg
  # beyond; window 2, far gain 0.5: 0.67 / 1.51 %, 0.33 / 1.14 deg; 0.81 / 2.04 %,
  # 1.03 / 5.21 deg; no filtering at all: 0.07 / 0.26 %, 0.27 / 1.49 deg; 0.26 / 1.43 %,
  # 1.57 / 7.84 deg.
  moving_average_window: 2        # frames, per marker (board method: of the board pose)
  history_timeout_s: 0.2          # older samples leave the moving average / low-pass memory
  lowpass_far_m: 6.0              # the low-pass gain falls linearly from 1 at 2.5 m ...
  lowpass_gain_far: 0.5           # ... to this gain (weight of a new sample) at lowpass_far_m
  ambiguity_ratio: 3.0            # IPPE: a solution whose reprojection error is within this
                                  # factor of the best one's is a candidate (flip handling)
  acquisition_ratio: 1.5          # without a reference pose, flipped candidates (normals more
                                  # than max_normal_deviation_deg apart) of two or more markers
                                  # are told apart only beyond this error ratio (one marker:
                                  # never); not told apart, their midpoint is taken if they are
                                  # within twice max_normal_deviation_deg (else: rejected)
  max_normal_deviation_deg: 30.0  # a pose whose normal is off the reference by more: rejected
  max_reprojection_error_px: 3.0  # a pose fitting its corners worse than this: rejected
  # Delay from image capture to the pose estimate (both camera modes; a frame is released
  # at its capture time plus this): a D455's colour image reaches the application about
  # 66 ms after capture (realsense-ros issue #2686, its latency test tool, D435 and D455),
  # and the detector takes 3-4 ms here (`dt2c bench vision`).
  latency_s: 0.07
  # Rendered camera: after a frame with every marker found, render and search only the region
  # around them (the renderer's cost grows with the pixels: 14.6 ms for the whole 848 x 480
  # frame against 3.3 ms for 250 x 180, VTK, measured); a region that misses a marker is
  # followed by the whole frame at the same instant, so nothing the whole frame shows is lost.
  # roi_margin_px on every side of the markers' bounding box: the 16 px the detector reads
  # around a marker (the least allowed) plus how far the markers may move between frames
  # (measured on the dynamic and static scenarios, rendered: at most 7 px a frame, 3.5 px
  # when the board is over 200 px across; no region missed a marker).
  region_of_interest: true
  roi_margin_px: 32.0
projected:
  pixel_noise_px: 0.3             # corner noise sigma (px)
  drop_probability: 0.0           # a frame is lost with this probability
  # The rendered detector's working limits (ProjectedMarkerDetector drops a marker beyond
  # either): its shortest side in px, and its viewing angle (between its normal and the line
  # from its centre to the camera). Each value is where the rendered camera finds half of the
  # markers, measured with `python -m dt2c_drake.bench.vision --limits --frames 12`
  # (848 x 480, VTK, 2 grey levels of sensor noise; 1-6 m, 0-85 deg) and `... --limits
  # --frames 16 --limit-distances 1 1.5 2 2.5 --limit-angles 70 72 74 76 78 80`.
  # Side: 10.5 px over viewing angles up to 72 deg (9.2 px up to 50 deg, 11 px at 50-70, 13.5
  # px at 70-75; a side limit rising with the angle agrees with the markers found in 96.2 %
  # of the cases against 95.6 %: not worth the form). Angle: 75.5 deg for markers of 12 px
  # and more (94-100 % found up to 73 deg, 5 % at 78). Within these limits the pose stays
  # usable with the previous frame's pose as reference: no frame rejected (but 2 of 12 of
  # the board method's at 3 m / 60 deg: an oblique marker's contour merged with the board's
  # margin, its corners 5 px off), orientation errors 0-2.4 deg median (board; 1.4-7.5 for the
  # far near-frontal board, ill-conditioned), 0.4-5.2 deg where under half of the markers are
  # found. A first frame of one marker is rejected (its flip cannot be told apart), in both
  # camera modes alike.
  min_marker_side_px: 10.5
  max_view_angle_deg: 75.0
  seed: 0                         # seeds the camera noise of both modes (a scenario: its seed)
