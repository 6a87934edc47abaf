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
import itertools
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo

from dt2c_drake.analysis.accuracy import corner_errors, estimate_errors
from dt2c_drake.markers import MarkerLayout, marker_layout
from dt2c_drake.perception.camera_model import (
    RENDERED_PIXEL_OFFSET_PX,
    RENDERERS,
    CameraConfig,
    Roi,
)
from dt2c_drake.perception.config import DetectorConfig, vision_config
from dt2c_drake.perception.pose import MarkerPoseEstimator
from dt2c_drake.perception.projection import (
    marker_view_angles_deg,
    project_points,
    visible_marker_corners,
)
from dt2c_drake.sim.noise import SensorNoise
from dt2c_drake.sim.scene import TargetScene

DISTANCES_M = (1.0, 2.5, 4.75, 6.0)
ANGLES_DEG = (0.0, 45.0)
# --limits: the grid of board distances and viewing angles.
LIMIT_DISTANCES_M = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
LIMIT_ANGLES_DEG = tuple(float(a) for a in range(0, 90, 5))
METHODS = ("board", "markers")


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


# --limits: the per-marker table's bins of viewing angle (deg) and shortest side (px).
_VIEW_BINS_DEG = tuple(float(a) for a in range(0, 95, 5))
_SIDE_BINS_PX = (0.0, 8.0, 10.0, 12.0, 14.0, 16.0, 20.0, 30.0, math.inf)


def marker_sides_px(X_CT: RigidTransform, layout: MarkerLayout, info: CameraInfo
                    ) -> np.ndarray:
    """Every marker's shortest projected side (px, layout order) at the true X_CT."""
    R, p = X_CT.rotation().matrix(), X_CT.translation()
    return np.array([np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1).min()
                     for uv in (project_points(R, p, layout.corners_T(m.id), info)[0]
                                for m in layout.markers)])


@dataclasses.dataclass
class _LimitCell:
    """One (distance, viewing angle) cell of ``--limits``: per marker seen (found, shortest
    side px, viewing angle deg); per method and memory ("first": a frame alone; "tracked":
    with the true pose as the previous estimate, i.e. its normal as the flip reference)
    per frame (pose given, position error %, orientation error deg)."""

    markers: list[tuple[bool, float, float]] = dataclasses.field(default_factory=list)
    any_found: list[bool] = dataclasses.field(default_factory=list)  # per frame
    poses: dict[str, list[tuple[bool, float, float]]] = dataclasses.field(
        default_factory=dict)

    def found_fraction(self) -> float:
        return float(np.mean([m[0] for m in self.markers]))

    def pose_figures(self, key: str) -> dict:
        """Fraction of frames with a pose, of frames with a marker found but no pose
        (rejected), and the medians / max of the errors of the poses given."""
        rows = self.poses[key]
        errors = np.array([r[1:] for r in rows if r[0]] or [(math.nan, math.nan)])
        rejected = [not r[0] for r, found in zip(rows, self.any_found, strict=True) if found]
        return {"pose_fraction": float(np.mean([r[0] for r in rows])),
                "rejected_fraction": float(np.mean(rejected)) if rejected else math.nan,
                "position_pct_median": float(np.median(errors[:, 0])),
                "rotation_deg_median": float(np.median(errors[:, 1])),
                "rotation_deg_max": float(np.max(errors[:, 1]))}


def _limit_estimators(info: CameraInfo, detector: DetectorConfig
                      ) -> dict[str, MarkerPoseEstimator]:
    """One estimator per method, the detector's configuration without temporal filtering
    (one frame's pose: window 1, low-pass gain 1)."""
    return {method: MarkerPoseEstimator(info, marker_layout(), dataclasses.replace(
        detector, method=method, moving_average_window=1, lowpass_gain_far=1.0))
        for method in METHODS}


def measure_limits(scene: TargetScene, camera: CameraConfig, detector: DetectorConfig,
                   distances: Sequence[float], angles: Sequence[float], frames: int,
                   seed: int) -> dict[tuple[float, float], _LimitCell]:
    """Renders the board at every (distance, viewing angle) ``frames`` times (jittered:
    distance 2 %, lateral offset 5 % of the distance, both signs of the angle), with the
    camera's sensor noise; records what :class:`_LimitCell` holds."""
    info = scene.camera.info
    layout = marker_layout()
    estimators = _limit_estimators(info, detector)
    noise = (SensorNoise((info.height(), info.width()), camera.noise_sigma, seed)
             if camera.noise_sigma > 0.0 else None)
    rng = np.random.default_rng(seed)
    cells: dict[tuple[float, float], _LimitCell] = {}
    frame = 0
    for distance in distances:
        for angle in angles:
            cell = cells.setdefault((distance, angle), _LimitCell())
            for k in range(frames):
                X_true = scene.place_seen_at(*_jittered(rng, distance, angle, k))
                R, p = X_true.rotation().matrix(), X_true.translation()
                image = scene.render()
                if noise is not None:
                    image = noise(image, frame)
                frame += 1
                corners = estimators[detector.method].detect_corners(
                    image, RENDERED_PIXEL_OFFSET_PX)
                seen = visible_marker_corners(R, p, info, layout)
                sides = marker_sides_px(X_true, layout, info)
                views = marker_view_angles_deg(R, p, layout)
                cell.markers += [(m.id in corners, float(sides[i]), float(views[i]))
                                 for i, m in enumerate(layout.markers) if m.id in seen]
                cell.any_found.append(bool(corners))
                for method, estimator in estimators.items():
                    for memory in ("first", "tracked"):
                        state = estimator.new_state()
                        if memory == "tracked":
                            state.filtered = (-camera.period_s, R, p)
                        estimate = estimator.update(state, corners, 0.0)
                        cell.poses.setdefault(f"{method} {memory}", []).append(
                            (False, math.nan, math.nan) if estimate is None else
                            (True, *estimate_errors(X_true, estimate.R_CT, estimate.p_CT)))
    return cells


def _marker_bins(cells: dict[tuple[float, float], _LimitCell]) -> np.ndarray:
    """Markers found / seen per (viewing angle bin, shortest side bin): (views, sides, 2)."""
    counts = np.zeros((len(_VIEW_BINS_DEG) - 1, len(_SIDE_BINS_PX) - 1, 2), dtype=int)
    for cell in cells.values():
        for found, side, view in cell.markers:
            i = np.searchsorted(_VIEW_BINS_DEG, view, side="right") - 1
            j = np.searchsorted(_SIDE_BINS_PX, side, side="right") - 1
            if 0 <= i < counts.shape[0]:
                counts[i, j] += (int(found), 1)
    return counts


def _print_limits(camera: CameraConfig, detector: DetectorConfig, frames: int,
                  cells: dict[tuple[float, float], _LimitCell]) -> None:
    print(f"detector limits: rendered camera ({camera.renderer}) {camera.width} x "
          f"{camera.height}, sensor noise {camera.noise_sigma:g} grey levels, corners "
          f"{detector.corner_refinement}; {frames} jittered poses per cell, both signs of the "
          "angle; one frame's pose, no temporal filtering (first: the frame alone; tracked: "
          "the true pose as the previous estimate, the flip reference)")
    print("found: markers found / in the image; none: frames with no marker found; side: "
          "the markers' shortest side (px, median); view: their own viewing angles (deg); "
          "rej: frames with a marker found but no pose; pos %, rot deg: median (rot / max)")
    print(f"{'dist':>4} {'angle':>5} | {'found':>5} {'none':>4} {'side':>4} {'view':>7} | "
          + " | ".join(f"{method + ' first: rej':>19} {'pos %':>5} {'rot':>10} | tracked: "
                       f"{'rej':>4} {'rot':>10}" for method in METHODS))
    for (distance, angle), cell in cells.items():
        views = [m[2] for m in cell.markers]
        row = (f"{distance:4.1f} {angle:5.0f} | {cell.found_fraction():5.2f} "
               f"{1.0 - np.mean(cell.any_found):4.2f} "
               f"{np.median([m[1] for m in cell.markers]):4.0f} "
               f"{min(views):3.0f}-{max(views):<3.0f}")
        for method in METHODS:
            first = cell.pose_figures(f"{method} first")
            tracked = cell.pose_figures(f"{method} tracked")
            row += (f" | {first['rejected_fraction']:19.2f} "
                    f"{first['position_pct_median']:5.2f} "
                    f"{first['rotation_deg_median']:4.1f}/{first['rotation_deg_max']:5.1f} | "
                    f"{tracked['rejected_fraction']:13.2f} "
                    f"{tracked['rotation_deg_median']:4.1f}/{tracked['rotation_deg_max']:5.1f}")
        print(row)
    counts = _marker_bins(cells)
    print("markers found / in the image, by their own viewing angle (rows, deg) and shortest "
          "side (columns, px)")
    print(f"{'view':>7} | " + " ".join(
        f"{f'{lo:g}-{hi:g}':>9}" for lo, hi in itertools.pairwise(_SIDE_BINS_PX)))
    for i, (lo, hi) in enumerate(itertools.pairwise(_VIEW_BINS_DEG)):
        if counts[i, :, 1].sum() == 0:
            continue
        print(f"{lo:3.0f}-{hi:<3.0f} | " + " ".join(
            f"{f'{found}/{n}':>9}" if n else f"{'':>9}" for found, n in counts[i]))


def _limits_figures(camera: CameraConfig, frames: int,
                    cells: dict[tuple[float, float], _LimitCell]) -> dict:
    """The ``--limits`` figures as ``--json`` writes them."""
    return {
        "renderer": camera.renderer, "width": camera.width, "height": camera.height,
        "noise_sigma": camera.noise_sigma, "frames_per_cell": frames,
        "cells": [{"distance_m": distance, "angle_deg": angle,
                   "found_fraction": cell.found_fraction(),
                   "side_px_median": float(np.median([m[1] for m in cell.markers])),
                   **{key.replace(" ", "_"): cell.pose_figures(key) for key in cell.poses}}
                  for (distance, angle), cell in cells.items()],
        "markers": [{"distance_m": distance, "angle_deg": angle, "found": found,
                     "side_px": side, "view_deg": view}
                    for (distance, angle), cell in cells.items()
                    for found, side, view in cell.markers]}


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
        _print_limits(camera, detector, args.frames, cells)
        if args.json:
            Path(args.json).write_text(json.dumps(_limits_figures(camera, args.frames, cells),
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
                            estimate_errors(X_true, estimate.R_CT, estimate.p_CT))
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
                            estimate_errors(X_true, estimate.R_CT, estimate.p_CT))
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
