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
    dt2c bench vision --limits [--limit-distances M ...] [--limit-angles DEG ...]
        [--frames N] [--json FILE]

``--json`` also writes the rendered cases' figures: per case the markers found, the corner
RMS error and mean error (bias, px: near 0 with the renderer's pixel offset), and the board
pose errors; and the median render and detector times.

``--limits`` measures instead the detector's working limits (the projected camera's
``min_marker_side_px`` and ``max_view_angle_deg`` in ``data/vision.yaml``): the board
rendered at every distance (default 1-6 m) and viewing angle (the angle between its normal
z_T and the line from {T} to the camera; default 0-85 degrees in steps of 5), ``--frames``
jittered poses each (both signs of the angle, lateral offsets up to 5 % of the distance),
with the camera's sensor noise. Per cell: the fraction of the markers in the image found,
their shortest sides and own viewing angles, and for both methods one frame's pose alone
("first") and with the true pose as the previous estimate ("tracked": the flip reference of
a tracking detector): the frames rejected (a marker found, no pose) and the median errors.
Then the markers found by their own viewing angle and shortest side. ``--json`` writes the
cells and every marker's (found, side, viewing angle).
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
from pydrake.math import RigidTransform

from dt2c_drake.analysis.accuracy import corner_errors, estimate_errors
from dt2c_drake.bench.vision_limits import (
    LIMIT_ANGLES_DEG,
    LIMIT_DISTANCES_M,
    jittered,
    limits_figures,
    measure_limits,
    print_limits,
)
from dt2c_drake.markers import marker_layout
from dt2c_drake.perception.camera_model import (
    RENDERED_PIXEL_OFFSET_PX,
    RENDERERS,
    CameraConfig,
    Roi,
)
from dt2c_drake.perception.config import VisionConfig, vision_config
from dt2c_drake.perception.pose import MarkerPoseEstimator
from dt2c_drake.perception.projection import visible_marker_corners
from dt2c_drake.sim.scene import TargetScene

DISTANCES_M = (1.0, 2.5, 4.75, 6.0)
ANGLES_DEG = (0.0, 45.0)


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


def _add_pose_errors(case: _Case, estimators: dict[str, MarkerPoseEstimator],
                     X_true: RigidTransform, corners: dict[int, np.ndarray]) -> None:
    """One frame's pose from ``corners`` by every method, scored against ``X_true``."""
    for method, estimator in estimators.items():
        estimate = estimator.update(estimator.new_state(), corners, 0.0)
        if estimate is not None:
            case.errors.setdefault(method, []).append(
                estimate_errors(X_true, estimate.R_CT, estimate.p_CT))


def _rendered_cases(scene: TargetScene, estimators: dict[str, MarkerPoseEstimator],
                    default: MarkerPoseEstimator, frames: int, rng: np.random.Generator
                    ) -> tuple[dict[tuple[float, float], _Case], list[float], list[float],
                               _Regions]:
    """Renders ``frames`` jittered poses per case and detects them with ``default`` (the
    configured method); returns the cases, the render and detector times per frame and the
    regions of interest."""
    scene.place(DISTANCES_M[0])
    scene.render()  # the first render builds the renderer's pipeline (about 0.1-0.5 s)
    render_s, detect_s, regions = [], [], _Regions()
    cases: dict[tuple[float, float], _Case] = {}
    for distance in DISTANCES_M:
        for angle in ANGLES_DEG:
            case = cases.setdefault((distance, angle), _Case())
            for k in range(frames):
                X_true = scene.place(*jittered(rng, distance, angle, k))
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
                _add_pose_errors(case, estimators, X_true, corners)
    return cases, render_s, detect_s, regions


def _print_rendered(camera: CameraConfig, frames: int,
                    cases: dict[tuple[float, float], _Case]) -> None:
    header = (f"{'dist m':>6} {'angle':>5} | {'markers':>11} {'corner px':>9} | "
              f"{'markers: pos %':>13} {'rot deg':>12} | {'board: pos %':>12} {'rot deg':>12}")
    print(f"rendered camera ({camera.renderer}) {camera.width} x {camera.height}, "
          f"{camera.fov_x_deg:g} deg horizontal FoV; {frames} jittered poses per case; "
          "one frame's pose, no temporal filtering: median / max")
    print(header)
    for (distance, angle), case in cases.items():
        e = np.concatenate(case.corner_errors)
        print(f"{distance:6.2f} {angle:5.0f} | {min(case.markers):3d}-{max(case.markers)} "
              f"avg {np.mean(case.markers):3.1f} {np.sqrt(np.mean(np.sum(e ** 2, axis=1))):9.2f} | "
              f"{case.pose_cells(frames)}")


def _print_projected(scene: TargetScene, estimators: dict[str, MarkerPoseEstimator],
                     default: MarkerPoseEstimator, config: VisionConfig, poses: int,
                     rng: np.random.Generator) -> None:
    """The pose errors from ground-truth corners plus the projected mode's pixel noise,
    ``poses`` jittered poses per case (no rendering)."""
    sigma = config.projected.pixel_noise_px
    print(f"projected corners, Gaussian noise sigma {sigma:g} px; {poses} poses "
          "per case; median / max")
    info = default.info
    for distance in DISTANCES_M:
        for angle in ANGLES_DEG:
            case = _Case()
            for k in range(poses):
                X_true = scene.place(*jittered(rng, distance, angle, k))
                seen = visible_marker_corners(X_true.rotation().matrix(), X_true.translation(),
                                              info, default.layout,
                                              config.projected.min_marker_side_px,
                                              config.projected.max_view_angle_deg)
                corners = {i: uv + rng.normal(0.0, sigma, uv.shape) for i, uv in seen.items()}
                case.markers.append(len(corners))
                _add_pose_errors(case, estimators, X_true, corners)
            print(f"{distance:6.2f} {angle:5.0f} | {min(case.markers):3d}-{max(case.markers)} "
                  f"avg {np.mean(case.markers):3.1f} {sigma * math.sqrt(2):9.2f} | "
                  f"{case.pose_cells(poses)}")


def _print_times(camera: CameraConfig, render_s: list[float], detect_s: list[float],
                 regions: _Regions, method: str, corners: str) -> None:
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
          f"(method {method}, corners {corners})")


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
    parser.add_argument("--limits", action="store_true",
                        help="instead: the detector's working limits over a grid of board "
                             "distances and viewing angles (rendered, with sensor noise)")
    parser.add_argument("--limit-distances", type=float, nargs="+",
                        default=list(LIMIT_DISTANCES_M), metavar="M",
                        help="--limits: board distances (m)")
    parser.add_argument("--limit-angles", type=float, nargs="+",
                        default=list(LIMIT_ANGLES_DEG), metavar="DEG",
                        help="--limits: board viewing angles (deg)")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.projected < 1 or args.seed < 0:
        raise ValueError(f"--frames and --projected must be at least 1 and --seed >= 0, got "
                         f"{args.frames}, {args.projected} and {args.seed}")
    if args.limits and (min(args.limit_distances) <= 0.0
                        or not all(0.0 <= a < 90.0 for a in args.limit_angles)):
        raise ValueError(f"--limit-distances must be positive and --limit-angles in [0, 90), "
                         f"got {args.limit_distances} and {args.limit_angles}")
    camera = dataclasses.replace(config.camera, width=args.width, height=args.height,
                                 renderer=args.renderer)
    scene = TargetScene(camera)
    if args.limits:
        detector = dataclasses.replace(config.detector, corner_refinement=args.corners)
        cells = measure_limits(scene, camera, detector, args.limit_distances,
                               args.limit_angles, args.frames, args.seed)
        print_limits(camera, detector, args.frames, cells)
        if args.json:
            Path(args.json).write_text(json.dumps(limits_figures(camera, args.frames, cells),
                                                  indent=1))
        return 0
    estimators = {}
    for method in ("markers", "board"):
        detector = dataclasses.replace(config.detector, method=method,
                                       corner_refinement=args.corners)
        estimators[method] = MarkerPoseEstimator(
            scene.camera.info, marker_layout(), detector)
    default = estimators[config.detector.method]
    rng = np.random.default_rng(args.seed)
    cases, render_s, detect_s, regions = _rendered_cases(scene, estimators, default,
                                                         args.frames, rng)
    _print_rendered(camera, args.frames, cases)
    if args.json:
        Path(args.json).write_text(json.dumps(_rendered_figures(
            camera, cases, render_s, detect_s, regions), indent=2))
    _print_projected(scene, estimators, default, config, args.projected, rng)
    _print_times(camera, render_s, detect_s, regions, config.detector.method, args.corners)
    return 0


if __name__ == "__main__":
    sys.exit(main())
