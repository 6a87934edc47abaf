"""``dt2c bench vision --limits``: the detector's working limits over a grid of board
distances and viewing angles (rendered, with the camera's sensor noise); see
:mod:`dt2c_drake.bench.vision` for what it prints and writes."""

import dataclasses
import itertools
import math
from collections.abc import Sequence

import numpy as np
from pydrake.systems.sensors import CameraInfo

from dt2c_drake.analysis.accuracy import estimate_errors, marker_sides_px
from dt2c_drake.markers import marker_layout
from dt2c_drake.perception.camera_model import RENDERED_PIXEL_OFFSET_PX, CameraConfig
from dt2c_drake.perception.config import DetectorConfig
from dt2c_drake.perception.pose import MarkerPoseEstimator
from dt2c_drake.perception.projection import marker_view_angles_deg, visible_marker_corners
from dt2c_drake.sim.noise import SensorNoise
from dt2c_drake.sim.scene import TargetScene

# The grid of board distances and viewing angles.
LIMIT_DISTANCES_M = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
LIMIT_ANGLES_DEG = tuple(float(a) for a in range(0, 90, 5))
METHODS = ("board", "markers")


def jittered(rng: np.random.Generator, distance: float, angle: float, k: int
              ) -> tuple[float, float, float]:
    """(distance, angle, lateral offset) of the k-th pose of a case."""
    return (distance * rng.uniform(0.98, 1.02), angle * (1 if k % 2 == 0 else -1),
            distance * rng.uniform(-0.05, 0.05))


# The per-marker table's bins of viewing angle (deg) and shortest side (px).
_VIEW_BINS_DEG = tuple(float(a) for a in range(0, 95, 5))
_SIDE_BINS_PX = (0.0, 8.0, 10.0, 12.0, 14.0, 16.0, 20.0, 30.0, math.inf)



@dataclasses.dataclass
class LimitCell:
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
                   seed: int) -> dict[tuple[float, float], LimitCell]:
    """Renders the board at every (distance, viewing angle) ``frames`` times (jittered:
    distance 2 %, lateral offset 5 % of the distance, both signs of the angle), with the
    camera's sensor noise; records what :class:`LimitCell` holds."""
    info = scene.camera.info
    layout = marker_layout()
    estimators = _limit_estimators(info, detector)
    noise = (SensorNoise((info.height(), info.width()), camera.noise_sigma, seed)
             if camera.noise_sigma > 0.0 else None)
    rng = np.random.default_rng(seed)
    cells: dict[tuple[float, float], LimitCell] = {}
    frame = 0
    for distance in distances:
        for angle in angles:
            cell = cells.setdefault((distance, angle), LimitCell())
            for k in range(frames):
                X_true = scene.place_seen_at(*jittered(rng, distance, angle, k))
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


def _marker_bins(cells: dict[tuple[float, float], LimitCell]) -> np.ndarray:
    """Markers found / seen per (viewing angle bin, shortest side bin): (views, sides, 2)."""
    counts = np.zeros((len(_VIEW_BINS_DEG) - 1, len(_SIDE_BINS_PX) - 1, 2), dtype=int)
    for cell in cells.values():
        for found, side, view in cell.markers:
            i = np.searchsorted(_VIEW_BINS_DEG, view, side="right") - 1
            j = np.searchsorted(_SIDE_BINS_PX, side, side="right") - 1
            if 0 <= i < counts.shape[0]:
                counts[i, j] += (int(found), 1)
    return counts


def print_limits(camera: CameraConfig, detector: DetectorConfig, frames: int,
                  cells: dict[tuple[float, float], LimitCell]) -> None:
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


def limits_figures(camera: CameraConfig, frames: int,
                    cells: dict[tuple[float, float], LimitCell]) -> dict:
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
