"""Meshcat: Drake's built-in server, live (``--meshcat``) and as a saved playback.

A run records every visualizer publish; :meth:`Playback.save` writes one self-contained
HTML file (``Meshcat.StaticHtml``: geometry, textures and the animation inlined) that plays
back in any browser with no server. Meshcat always binds a free port (``port=0`` unless one
is asked for), so tests never clash.

The saved playback opens framed on the whole run: while recording, :class:`SceneExtent`
samples the world-frame bounding box of every moving body (the robot and the target, their
ground-truth poses from the plant); :func:`framing_camera` turns those boxes into an oblique
top view that holds all of them, set with ``Meshcat.SetCameraPose`` before the HTML is
written.
"""

import logging
import math
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    FrameId,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    QueryObject,
    Role,
    SceneGraph,
    SceneGraphInspector,
)
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem

log = logging.getLogger(__name__)

# 32 frames per simulated second: smooth playback, small HTML files.
_PUBLISH_PERIOD_S = 1.0 / 32.0
# The framing's samples of the run: 8 a simulated second. Between two, the robot's base (at
# most 1 m/s) and the target (1.5 m/s at the shipped scenarios' peak) move at most 0.19 m,
# which the framing's margin holds; a sample costs about 0.1 ms (nine bodies).
_EXTENT_PERIOD_S = 1.0 / 8.0

# Meshcat's default camera (its viewer's ``create_camera``): a three.js PerspectiveCamera with
# a 75 degree vertical field of view, near 0.01 m, far 100 m; the horizontal field of view
# follows the window's shape, as wide as the vertical one in a square window, wider in a
# landscape one.
MESHCAT_FOV_Y_DEG = 75.0
MESHCAT_FAR_M = 100.0


def framing_camera(points: np.ndarray, elevation_deg: float = 55.0, fill: float = 0.9,
                   fov_y_deg: float = MESHCAT_FOV_Y_DEG) -> tuple[np.ndarray, np.ndarray]:
    """The camera position and view target (world frame, z up; ``Meshcat.SetCameraPose``'s
    arguments) of an oblique top view that holds every point of ``points`` (N x 3).

    The view target is the centre of the points' bounding box. The camera looks down on it
    at ``elevation_deg`` above the horizontal, across the box's longer horizontal side (from
    -y when the box is longer in x, so that +x runs to the right; from +x otherwise, +y to
    the right): the run's long extent lies along the window's wider axis. The camera is
    upright (its right axis horizontal), as ``SetCameraPose`` orients it. Its distance is the
    smallest at which all eight corners of the box project within ``fill`` of the image's
    half-height from the centre, both across and up, for a vertical field of view of
    ``fov_y_deg``: in view in any window at least as wide as it is high, with a margin of
    1 - ``fill``. The box is convex and so is that pyramid of view: with its corners, every
    point is in view.

    Raises ValueError without a finite point."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        raise ValueError("framing_camera: no finite point to frame")
    low, high = points.min(axis=0), points.max(axis=0)
    target = 0.5 * (low + high)
    extent = high - low
    # the view's horizontal heading and the image's right axis
    heading, right = ((np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
                      if extent[0] >= extent[1] else
                      (np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])))
    elevation = math.radians(elevation_deg)
    back = -math.cos(elevation) * heading + np.array([0.0, 0.0, math.sin(elevation)])
    up = np.cross(back, right)  # the image's up axis: right x up = back (toward the camera)
    tan_half = fill * math.tan(0.5 * math.radians(fov_y_deg))
    corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1])
                        for z in (low[2], high[2])]) - target
    # corner c is in view at distance d if max(|c.right|, |c.up|) <= (d - c.back) tan_half
    off_axis = np.maximum(np.abs(corners @ right), np.abs(corners @ up))
    distance = max(float(np.max(corners @ back + off_axis / tan_half)), 1e-3)
    return target + distance * back, target


def _corners_by_frame(inspector: SceneGraphInspector) -> dict[FrameId, np.ndarray]:
    """The corners (3 x 8k) of the bounding boxes of every illustration geometry, in the
    frame of the body that carries it, for every frame but the world's (nothing there moves;
    a half space has no box)."""
    corners: dict[FrameId, list[np.ndarray]] = {}
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]).T
    for geometry in inspector.GetAllGeometryIds(Role.kIllustration):
        frame = inspector.GetFrameId(geometry)
        obb = inspector.GetObbInGeometryFrame(geometry)
        if frame == inspector.world_frame_id() or obb is None:
            continue
        X_FB = inspector.GetPoseInFrame(geometry) @ obb.pose()  # the box's frame in F
        corners.setdefault(frame, []).append(X_FB.multiply(obb.half_width()[:, None] * signs))
    return {frame: np.hstack(boxes) for frame, boxes in corners.items()}


class SceneExtent(LeafSystem):
    """Samples, every ``period_s``, the world-frame axis-aligned bounding box of every body
    with illustration geometry (the robot, the target) from the scene graph's poses.

    Publishing only (no state): the boxes live in this object, one simulation per diagram."""

    def __init__(self, period_s: float = _EXTENT_PERIOD_S) -> None:
        super().__init__()
        self.query = self.DeclareAbstractInputPort("query", AbstractValue.Make(QueryObject()))
        self._corners: dict[FrameId, np.ndarray] | None = None
        self._boxes: list[np.ndarray] = []
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._sample)

    def _sample(self, context: Context) -> None:
        query = self.query.Eval(context)
        if self._corners is None:  # the geometry is fixed once the diagram is built
            self._corners = _corners_by_frame(query.inspector())
        if not self._corners:
            return
        p_W = []
        for frame, corners_F in self._corners.items():
            X_WF = query.GetPoseInWorld(frame).GetAsMatrix34()
            p_W.append(X_WF[:, :3] @ corners_F + X_WF[:, 3:])
        p_W = np.hstack(p_W)
        self._boxes.append(np.stack([p_W.min(axis=1), p_W.max(axis=1)]))

    def points(self) -> np.ndarray:
        """The low and high corner of every sample's box (2K x 3; empty before a sample)."""
        return np.vstack(self._boxes) if self._boxes else np.zeros((0, 3))


def start_meshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server on ``port`` (None: a free one); prints where to open it."""
    meshcat = Meshcat(port=port if port is not None else 0)
    log.info("Meshcat is at %s", meshcat.web_url())
    return meshcat


class Playback:
    """Adds a recording Meshcat visualizer of ``scene_graph`` to ``builder``, and the
    :class:`SceneExtent` that frames the saved playback."""

    def __init__(self, builder: DiagramBuilder, scene_graph: SceneGraph,
                 meshcat: Meshcat | None = None) -> None:
        live = meshcat is not None  # a served scene moves while recording; a recording only
        self.meshcat = meshcat or start_meshcat()  # does not spend time on that
        params = MeshcatVisualizerParams(publish_period=_PUBLISH_PERIOD_S)
        self.visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph.get_query_output_port(), self.meshcat, params)
        self.visualizer.set_name("meshcat_visualizer")
        self.visualizer.StartRecording(set_transforms_while_recording=live)
        self.extent = builder.AddNamedSystem("playback_extent", SceneExtent())
        builder.Connect(scene_graph.get_query_output_port(), self.extent.query)

    def frame_run(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Points the viewer's camera at the whole run so far (:func:`framing_camera` of the
        sampled boxes); returns (camera, target), or None before the first sample."""
        points = self.extent.points()
        if len(points) == 0:
            return None
        camera, target = framing_camera(points)
        reach = np.linalg.norm(camera - target) + 0.5 * np.linalg.norm(np.ptp(points, axis=0))
        if reach > MESHCAT_FAR_M:
            log.warning("the run reaches %.0f m from the viewer's camera, beyond its far "
                        "plane (%g m): the far part is not drawn", reach, MESHCAT_FAR_M)
        self.meshcat.SetCameraPose(camera, target)
        return camera, target

    def save(self, filename: str | Path) -> Path:
        """Publishes the recording, frames the run and writes the self-contained HTML
        playback."""
        self.visualizer.StopRecording()
        self.visualizer.PublishRecording()
        self.frame_run()
        path = Path(filename)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.meshcat.StaticHtml())
        return path
