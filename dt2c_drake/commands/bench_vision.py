"""Benchmark of the rendered camera and the marker detector (``dt2c bench vision``).

Renders the target straight on and at 45 degrees at 1, 2.5, 4.75 and 6 m (a few jittered
poses each), and prints per case: markers found, the detected corners' RMS distance to
their ground-truth projections (px), position error (% of the distance) and orientation
error (deg) of one frame's pose for both fusion methods (single markers fused at {T}; whole
board in one solvePnP), the median render and detector times per frame. A second table
repeats the pose errors on the same kind of poses with ground-truth corners plus Gaussian
noise of the projected mode's sigma (many poses, no rendering).

    dt2c bench vision [--width W --height H] [--frames N] [--corners edges|subpix]
        [--renderer vtk|gl] [--json FILE]

``--json`` also writes the rendered cases' figures: per case the markers found, the corner
RMS error and mean error (bias, px: near 0 with the renderer's pixel offset), and the board
pose errors; and the median render and detector times.
"""

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from dt2c_drake.camera import (
    RENDERED_PIXEL_OFFSET_PX,
    RENDERERS,
    CameraConfig,
    Roi,
    add_eye_in_hand_camera,
)
from dt2c_drake.markers import MarkerLayout, marker_layout
from dt2c_drake.models import ARM_HOME, CAMERA_FRAME, TARGET_FRAME, add_robot, add_target
from dt2c_drake.vision import (
    MarkerPoseEstimator,
    project_points,
    visible_marker_corners,
    vision_config,
)

# Camera-forward arm configuration: {C} about 1.0 m high looking along the base's +x.
Q_ARM_FORWARD = ARM_HOME
DISTANCES_M = (1.0, 2.5, 4.75, 6.0)
ANGLES_DEG = (0.0, 45.0)


class TargetScene:
    """Robot (camera forward) and target in a plant with the rendered camera; places the
    target at a distance and angle in front of the camera and renders one frame.
    ``layout`` is what the renderer shows (drop markers from it to occlude them)."""

    def __init__(self, camera: CameraConfig, layout: MarkerLayout | None = None) -> None:
        builder = DiagramBuilder()
        self.plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
        self.robot = add_robot(self.plant)
        self.target = add_target(self.plant, layout)
        self.plant.Finalize()
        self.camera = add_eye_in_hand_camera(builder, self.plant, scene_graph, camera)
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self._plant_context = self.plant.GetMyContextFromRoot(self.context)
        self._camera_context = self.camera.GetMyContextFromRoot(self.context)
        self.plant.SetPositions(self._plant_context, self.robot,
                                np.r_[0.0, 0.0, 0.0, Q_ARM_FORWARD])
        self.X_WC = self.plant.GetFrameByName(CAMERA_FRAME).CalcPoseInWorld(self._plant_context)
        self._frame_T = self.plant.GetFrameByName(TARGET_FRAME)
        X_VT = self._frame_T.GetFixedPoseInBodyFrame()
        self._p_VT = X_VT.translation()

    def place(self, distance_m: float, angle_deg: float = 0.0, lateral_m: float = 0.0
              ) -> RigidTransform:
        """Puts {T} ``distance_m`` ahead of the camera (horizontally, at the board's height),
        ``lateral_m`` to the camera's left, the board turned by ``angle_deg`` about the
        vertical. Returns the true X_CT."""
        p_WC = self.X_WC.translation()
        forward = self.X_WC.rotation().matrix()[:, 2]
        forward = np.array([forward[0], forward[1], 0.0]) / math.hypot(forward[0], forward[1])
        left = np.array([-forward[1], forward[0], 0.0])
        p_WT = p_WC + distance_m * forward + lateral_m * left
        yaw = math.atan2(forward[1], forward[0]) + math.radians(angle_deg)
        p_WV = p_WT - RotationMatrix.MakeZRotation(yaw) @ self._p_VT
        self.plant.SetPositions(self._plant_context, self.target, [p_WV[0], p_WV[1], yaw])
        return self.X_WC.inverse() @ self._frame_T.CalcPoseInWorld(self._plant_context)

    def render(self, roi: Roi | None = None) -> np.ndarray:
        """The colour image (H x W x 4 uint8) at the current poses, or its region ``roi``
        (the camera's ``roi_image``)."""
        if roi is None:
            return self.camera.color_image.Eval(self._camera_context).data.copy()
        self.camera.roi.FixValue(self._camera_context, roi.as_vector())
        return self.camera.roi_image.Eval(self._camera_context).data.copy()


def pose_errors(X_true: RigidTransform, R_CT: np.ndarray, p_CT: np.ndarray
                ) -> tuple[float, float]:
    """(position error in % of the distance, orientation error in degrees)."""
    distance = np.linalg.norm(X_true.translation())
    dp = np.linalg.norm(p_CT - X_true.translation())
    dR = X_true.rotation().matrix().T @ R_CT
    angle = math.degrees(math.acos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))
    return 100.0 * dp / distance, angle


def corner_errors(X_true: RigidTransform, corners: dict[int, np.ndarray],
                  estimator: MarkerPoseEstimator) -> np.ndarray:
    """Detected minus ground-truth-projected corners (N x 2, px)."""
    R, p = X_true.rotation().matrix(), X_true.translation()
    return np.concatenate([c - project_points(R, p, estimator.layout.corners_T(k),
                                              estimator.info)[0]
                           for k, c in corners.items()] or [np.zeros((0, 2))])


@dataclasses.dataclass
class _Case:
    markers: list[int] = dataclasses.field(default_factory=list)
    corner_errors: list[np.ndarray] = dataclasses.field(default_factory=list)
    errors: dict[str, list[tuple[float, float]]] = dataclasses.field(default_factory=dict)

    def pose_cells(self, frames: int) -> str:
        cells = []
        for method in ("markers", "board"):
            e = np.array(self.errors.get(method, [(math.nan, math.nan)]))
            n_ok = len(self.errors.get(method, []))
            cells.append(f"{np.median(e[:, 0]):5.2f} /{np.max(e[:, 0]):5.2f} "
                         f"{np.median(e[:, 1]):5.2f} /{np.max(e[:, 1]):5.1f}"
                         + ("" if n_ok == frames else f" ({n_ok} ok)"))
        return " | ".join(cells)


def _jittered(rng: np.random.Generator, distance: float, angle: float, k: int
              ) -> tuple[float, float, float]:
    """(distance, angle, lateral offset) of the k-th pose of a case."""
    return (distance * rng.uniform(0.98, 1.02), angle * (1 if k % 2 == 0 else -1),
            distance * rng.uniform(-0.05, 0.05))


@dataclasses.dataclass
class _Regions:
    """The regions of interest rendered (one per frame with every marker found, around
    them, as the detector would look at the next frame) and how their corners compare with
    the whole frame's."""

    render_s: list[float] = dataclasses.field(default_factory=list)
    pixels: list[int] = dataclasses.field(default_factory=list)
    max_diff_px: float = 0.0
    same_markers: int = 0

    def compare(self, roi: Roi, whole: dict[int, np.ndarray],
                region: dict[int, np.ndarray]) -> None:
        self.pixels.append(roi.width * roi.height)
        if sorted(region) == sorted(whole):
            self.same_markers += 1
            self.max_diff_px = max([self.max_diff_px] + [
                float(np.abs(region[k] - whole[k]).max()) for k in whole])


def _rendered_figures(camera: CameraConfig, cases: dict[tuple[float, float], _Case],
                      render_s: list[float], detect_s: list[float], regions: _Regions
                      ) -> dict:
    """The rendered cases as ``--json`` writes them."""
    figures = []
    for (distance, angle), case in cases.items():
        e = np.concatenate(case.corner_errors)
        board = np.array(case.errors.get("board", [(math.nan, math.nan)]))
        figures.append({
            "distance_m": distance, "angle_deg": angle, "markers_min": min(case.markers),
            "markers_mean": float(np.mean(case.markers)),
            "corner_rms_px": float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))),
            "corner_bias_px": e.mean(axis=0).tolist(),
            "board_frames": len(case.errors.get("board", [])),
            "board_position_pct_median": float(np.median(board[:, 0])),
            "board_rotation_deg_median": float(np.median(board[:, 1]))})
    return {"renderer": camera.renderer, "width": camera.width, "height": camera.height,
            "render_ms_median": 1e3 * float(np.median(render_s)),
            "detect_ms_median": 1e3 * float(np.median(detect_s)),
            "region_frames": len(regions.render_s), "region_same_markers": regions.same_markers,
            "region_corner_max_diff_px": regions.max_diff_px,
            "region_render_ms_median": 1e3 * float(np.median(regions.render_s or [math.nan])),
            "cases": figures}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c bench vision", description=__doc__.split(
        "\n\n")[0])
    config = vision_config()
    parser.add_argument("--width", type=int, default=config.camera.width)
    parser.add_argument("--height", type=int, default=config.camera.height)
    parser.add_argument("--frames", type=int, default=8, help="jittered poses per case")
    parser.add_argument("--corners", choices=("edges", "subpix"),
                        default=config.detector.corner_refinement, help="corner refinement")
    parser.add_argument("--projected", type=int, default=200,
                        help="poses per case with projected corners")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--renderer", choices=RENDERERS, default=config.camera.renderer,
                        help="Drake's renderer (gl: needs an X display)")
    parser.add_argument("--json", help="also write the rendered cases' figures to this file")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.projected < 1 or args.seed < 0:
        raise ValueError(f"--frames and --projected must be at least 1 and --seed >= 0, got "
                         f"{args.frames}, {args.projected} and {args.seed}")
    camera = dataclasses.replace(config.camera, width=args.width, height=args.height,
                                 renderer=args.renderer)
    scene = TargetScene(camera)
    estimators = {}
    for method in ("markers", "board"):
        detector = dataclasses.replace(config.detector, method=method,
                                       corner_refinement=args.corners)
        estimators[method] = MarkerPoseEstimator(
            scene.camera.info, marker_layout(), detector)
    default = estimators[config.detector.method]
    rng = np.random.default_rng(args.seed)
    scene.place(DISTANCES_M[0])
    scene.render()  # the first render builds the renderer's pipeline (about 0.1-0.5 s)
    render_s, detect_s, regions = [], [], _Regions()
    cases: dict[tuple[float, float], _Case] = {}
    for distance in DISTANCES_M:
        for angle in ANGLES_DEG:
            case = cases.setdefault((distance, angle), _Case())
            for k in range(args.frames):
                X_true = scene.place(*_jittered(rng, distance, angle, k))
                t0 = time.perf_counter()
                image = scene.render()
                t1 = time.perf_counter()
                corners = default.detect_corners(image, RENDERED_PIXEL_OFFSET_PX)
                default.update(default.new_state(), corners, 0.0)
                detect_s.append(time.perf_counter() - t0 - (t1 - t0))
                render_s.append(t1 - t0)
                roi = default.detection_roi(corners)
                if not roi.is_whole(default.info):  # every marker found: the next frame's region
                    t0 = time.perf_counter()
                    region = scene.render(roi)
                    regions.render_s.append(time.perf_counter() - t0)
                    regions.compare(roi, corners,
                                    default.detect_corners(region, RENDERED_PIXEL_OFFSET_PX, roi))
                case.markers.append(len(corners))
                case.corner_errors.append(corner_errors(X_true, corners, default))
                for method, estimator in estimators.items():
                    estimate = estimator.update(estimator.new_state(), corners, 0.0)
                    if estimate is not None:
                        case.errors.setdefault(method, []).append(
                            pose_errors(X_true, estimate.R_CT, estimate.p_CT))
    header = (f"{'dist m':>6} {'angle':>5} | {'markers':>11} {'corner px':>9} | "
              f"{'markers: pos %':>13} {'rot deg':>12} | {'board: pos %':>12} {'rot deg':>12}")
    print(f"rendered camera ({camera.renderer}) {camera.width} x {camera.height}, "
          f"{camera.fov_x_deg:g} deg horizontal FoV; {args.frames} jittered poses per case; "
          "one frame's pose, no temporal filtering: median / max")
    print(header)
    for (distance, angle), case in cases.items():
        e = np.concatenate(case.corner_errors)
        print(f"{distance:6.2f} {angle:5.0f} | {min(case.markers):3d}-{max(case.markers)} "
              f"avg {np.mean(case.markers):3.1f} {np.sqrt(np.mean(np.sum(e ** 2, axis=1))):9.2f} | "
              f"{case.pose_cells(args.frames)}")
    if args.json:
        Path(args.json).write_text(json.dumps(_rendered_figures(
            camera, cases, render_s, detect_s, regions), indent=2))
    sigma = config.projected.pixel_noise_px
    print(f"projected corners, Gaussian noise sigma {sigma:g} px; {args.projected} poses "
          "per case; median / max")
    info = default.info
    for distance in DISTANCES_M:
        for angle in ANGLES_DEG:
            case = _Case()
            for k in range(args.projected):
                X_true = scene.place(*_jittered(rng, distance, angle, k))
                seen = visible_marker_corners(X_true.rotation().matrix(), X_true.translation(),
                                              info, default.layout,
                                              config.projected.min_marker_side_px,
                                              config.projected.max_view_angle_deg)
                corners = {i: uv + rng.normal(0.0, sigma, uv.shape) for i, uv in seen.items()}
                case.markers.append(len(corners))
                for method, estimator in estimators.items():
                    estimate = estimator.update(estimator.new_state(), corners, 0.0)
                    if estimate is not None:
                        case.errors.setdefault(method, []).append(
                            pose_errors(X_true, estimate.R_CT, estimate.p_CT))
            print(f"{distance:6.2f} {angle:5.0f} | {min(case.markers):3d}-{max(case.markers)} "
                  f"avg {np.mean(case.markers):3.1f} {sigma * math.sqrt(2):9.2f} | "
                  f"{case.pose_cells(args.projected)}")
    print(f"render   per frame: median {1e3 * np.median(render_s):5.1f} ms, "
          f"p99 {1e3 * np.percentile(render_s, 99):5.1f} ms")
    if regions.render_s:
        share = 100.0 * np.median(regions.pixels) / (camera.width * camera.height)
        print(f"region of interest (frames with every marker found, {len(regions.render_s)} of "
              f"{len(render_s)}; median {share:.0f} % of the frame): render median "
              f"{1e3 * np.median(regions.render_s):5.1f} ms, p99 "
              f"{1e3 * np.percentile(regions.render_s, 99):5.1f} ms; its corners against the "
              f"whole frame's: max difference {regions.max_diff_px:.1e} px, the same markers "
              f"in {regions.same_markers} of {len(regions.render_s)}")
    print(f"detector per frame: median {1e3 * np.median(detect_s):5.1f} ms, "
          f"p99 {1e3 * np.percentile(detect_s, 99):5.1f} ms "
          f"(method {config.detector.method}, corners {args.corners})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
