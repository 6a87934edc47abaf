"""Simulated faults (the scenario's ``faults:`` section): what a controller that leaves the lab
meets. Sensing faults act on each camera frame, in both camera modes, between the corners a
frame gives (rendered: detected; projected: projected) and the pose estimator, or on the
estimator's pose (outliers); controller stalls act in the whole-body controller.

Schema (every key optional; default: no fault):

- ``drop_probability`` [0]: a frame is lost with this probability (on top of the projected
  camera's own ``projected.drop_probability``).
- ``burst_probability`` [0], ``burst_frames`` [1]: a burst of ``burst_frames`` lost frames
  starts at a frame with this probability.
- ``occlusions`` [[t_start_s, duration_s], ...]: the whole board hidden (no marker seen).
- ``marker_occlusions`` [{start_s, duration_s, markers: [ids]}, ...]: one to three of the
  board's markers hidden.
- ``extra_latency_s`` [0]: added to the detector's image-to-estimate latency.
- ``corner_noise_px`` [0]: Gaussian noise (sigma, px) added to every corner.
- ``outlier_probability`` [0]: a frame's pose is replaced by a wrong one, half of them the
  flipped pose of the IPPE ambiguity (the board's normal mirrored about the line of sight),
  half a grossly wrong one (distance off by up to 50 %, 0.1-0.3 m aside, turned 20-60 deg).
- ``nonfinite_probability`` [0]: one marker's corners of a frame are NaN.
- ``controller_stalls`` [[t_start_s, duration_s], ...]: the controller sends no new command.

Every draw of frame k comes from a generator seeded with (seed, k, a stream of its own):
reproducible, independent of the camera noise and of which other faults are on.
"""

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from dt2c_drake.config import ConfigError

# Streams of the fault generators (with the run's seed and the frame index).
_STREAM_FRAME, _STREAM_BURST, _STREAM_OUTLIER = 0xFA17, 0xB125, 0x0F11
# The grossly wrong pose (an outlier that is not the flip): ranges of its errors.
_GROSS_SCALE = (0.5, 1.5)          # of the distance
_GROSS_ASIDE_M = (0.1, 0.3)        # across the line of sight
_GROSS_TURN_DEG = (20.0, 60.0)     # about a random axis


@dataclasses.dataclass
class MarkerOcclusion:
    """Markers ``markers`` hidden from ``start_s`` for ``duration_s``."""

    start_s: float = 0.0
    duration_s: float = 0.0
    markers: list[int] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class FaultsConfig:
    """The ``faults:`` section (see the module docstring)."""

    drop_probability: float = 0.0
    burst_probability: float = 0.0
    burst_frames: int = 1
    occlusions: list[list[float]] = dataclasses.field(default_factory=list)
    marker_occlusions: list[MarkerOcclusion] = dataclasses.field(default_factory=list)
    extra_latency_s: float = 0.0
    corner_noise_px: float = 0.0
    outlier_probability: float = 0.0
    nonfinite_probability: float = 0.0
    controller_stalls: list[list[float]] = dataclasses.field(default_factory=list)

    def validate(self, source: str, marker_ids: Sequence[int]) -> None:
        """Raises ConfigError naming the key (``faults.<key>``) and the value."""
        def need(ok: bool, key: str, what: str) -> None:
            if not ok:
                raise ConfigError(f"{source}: key 'faults.{key}': {what}")

        for key in ("drop_probability", "burst_probability", "outlier_probability",
                    "nonfinite_probability"):
            value = getattr(self, key)
            need(0.0 <= value < 1.0, key, f"must be in [0, 1), got {value}")
        need(self.burst_frames >= 1, "burst_frames", f"must be >= 1, got {self.burst_frames}")
        need(self.extra_latency_s >= 0.0, "extra_latency_s",
             f"must be >= 0, got {self.extra_latency_s}")
        need(self.corner_noise_px >= 0.0, "corner_noise_px",
             f"must be >= 0, got {self.corner_noise_px}")
        for key in ("occlusions", "controller_stalls"):
            for i, interval in enumerate(getattr(self, key)):
                need(len(interval) == 2 and all(math.isfinite(v) for v in interval)
                     and interval[0] >= 0.0 and interval[1] > 0.0, f"{key}[{i}]",
                     f"expected [t_start_s >= 0, duration_s > 0], got {interval}")
        for i, o in enumerate(self.marker_occlusions):
            key = f"marker_occlusions[{i}]"
            need(o.start_s >= 0.0 and o.duration_s > 0.0, key,
                 f"expected start_s >= 0 and duration_s > 0, got {o.start_s}, {o.duration_s}")
            need(1 <= len(set(o.markers)) <= 3 and len(set(o.markers)) == len(o.markers),
                 f"{key}.markers", f"expected one to three distinct marker ids, got "
                 f"{o.markers}")
            unknown = sorted(set(o.markers) - set(marker_ids))
            need(not unknown, f"{key}.markers", f"ids {unknown} are not on the board "
                 f"(ids {list(marker_ids)})")

    @property
    def sensing(self) -> bool:
        """Whether any fault acts on the camera frames."""
        return bool(self.drop_probability or self.burst_probability or self.occlusions
                    or self.marker_occlusions or self.extra_latency_s or self.corner_noise_px
                    or self.outlier_probability or self.nonfinite_probability)

    def stall_intervals(self) -> list[tuple[float, float]]:
        """``controller_stalls`` as (t_start_s, duration_s) tuples."""
        return [(float(a), float(b)) for a, b in self.controller_stalls]


def _within(intervals: Sequence[Sequence[float]], t: float) -> bool:
    return any(start <= t < start + duration for start, duration in intervals)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation of ``angle`` about the unit ``axis`` (Drake's)."""
    return RotationMatrix(AngleAxis(angle, axis)).matrix()


def flipped_pose(R_CT: np.ndarray, p_CT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The other solution of the planar pose ambiguity: the board's normal mirrored about
    the line of sight, its position kept (the IPPE candidate a detector may pick)."""
    sight = -p_CT / np.linalg.norm(p_CT)  # from {T} toward {C}
    n = R_CT[:, 2]
    n_flipped = 2.0 * float(n @ sight) * sight - n
    axis = np.cross(n, n_flipped)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:  # seen straight on: the two solutions coincide
        return R_CT.copy(), p_CT.copy()
    angle = math.atan2(s, float(n @ n_flipped))
    return _rotation(axis / s, angle) @ R_CT, p_CT.copy()


def gross_pose(R_CT: np.ndarray, p_CT: np.ndarray, rng: np.random.Generator
               ) -> tuple[np.ndarray, np.ndarray]:
    """A grossly wrong pose: the distance scaled, moved aside and turned (module docstring)."""
    sight = p_CT / np.linalg.norm(p_CT)
    aside = np.cross(sight, rng.normal(size=3))
    aside *= rng.uniform(*_GROSS_ASIDE_M) / max(float(np.linalg.norm(aside)), 1e-12)
    axis = rng.normal(size=3)
    axis /= max(float(np.linalg.norm(axis)), 1e-12)
    turn = math.radians(rng.uniform(*_GROSS_TURN_DEG))
    return _rotation(axis, turn) @ R_CT, p_CT * rng.uniform(*_GROSS_SCALE) + aside


class FrameFaults:
    """The sensing faults of a run (``config``, ``seed``) for a camera of ``period_s``:
    :meth:`corrupt` for a frame's corners, :meth:`corrupt_pose` for its pose."""

    def __init__(self, config: FaultsConfig, seed: int, period_s: float) -> None:
        self.config = config
        self.extra_latency_s = config.extra_latency_s
        self._seed = int(seed)
        self._period_s = period_s

    def frame_index(self, t: float) -> int:
        return round(t / self._period_s)

    def _in_burst(self, frame: int) -> bool:
        cfg = self.config
        if not cfg.burst_probability:
            return False
        return any(np.random.default_rng([self._seed, j, _STREAM_BURST]).random()
                   < cfg.burst_probability
                   for j in range(max(frame - cfg.burst_frames + 1, 0), frame + 1))

    def corrupt(self, t: float, corners: dict[int, np.ndarray] | None
                ) -> dict[int, np.ndarray] | None:
        """The corners of the frame captured at ``t`` after the faults: None if the frame is
        lost (or was already), {} if the board is hidden; else the markers left, noisy or
        non-finite as drawn."""
        if corners is None:
            return None
        cfg, frame = self.config, self.frame_index(t)
        rng = np.random.default_rng([self._seed, frame, _STREAM_FRAME])
        drop, nonfinite, which = rng.random(3)  # drawn whatever is on: streams stay apart
        if drop < cfg.drop_probability or self._in_burst(frame):
            return None
        if _within(cfg.occlusions, t):
            return {}
        hidden = {m for o in cfg.marker_occlusions if o.start_s <= t < o.start_s + o.duration_s
                  for m in o.markers}
        out = {k: c for k, c in corners.items() if k not in hidden}
        if cfg.corner_noise_px and out:
            noise = rng.normal(0.0, cfg.corner_noise_px, (len(out), 4, 2))
            out = {k: c + n for (k, c), n in zip(sorted(out.items()), noise, strict=True)}
        if nonfinite < cfg.nonfinite_probability and out:
            ids = sorted(out)
            out[ids[int(which * len(ids))]] = np.full((4, 2), np.nan)
        return out

    def corrupt_pose(self, t_capture: float, R_CT: np.ndarray, p_CT: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray] | None:
        """The wrong pose that replaces the frame captured at ``t_capture``'s, or None (no
        outlier in that frame)."""
        if not self.config.outlier_probability:
            return None
        rng = np.random.default_rng([self._seed, self.frame_index(t_capture), _STREAM_OUTLIER])
        outlier, kind = rng.random(2)
        if outlier >= self.config.outlier_probability:
            return None
        return flipped_pose(R_CT, p_CT) if kind < 0.5 else gross_pose(R_CT, p_CT, rng)
