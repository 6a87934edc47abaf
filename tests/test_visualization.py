"""The saved Meshcat playback opens framed on the whole run: the framing camera holds every
point of a path in view, and the saved HTML carries that camera."""

import base64
import math
import re
import struct

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import PrismaticJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from dt2c_drake.sim.visualization import MESHCAT_FOV_Y_DEG, Playback, framing_camera

# framing_camera holds the run within this fraction of the image's half-height.
FILL = 0.9


def image_coordinates(points: np.ndarray, camera: np.ndarray, target: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x right, y up, depth) of each point in an upright pinhole camera at ``camera``
    looking at ``target`` (the look-at that ``Meshcat.SetCameraPose`` sets), x and y in units
    of the image's half-height at Meshcat's vertical field of view."""
    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rays = points - camera
    depth = rays @ forward
    scale = depth * math.tan(math.radians(MESHCAT_FOV_Y_DEG / 2))
    return rays @ right / scale, rays @ up / scale, depth


def box_corners(points: np.ndarray) -> np.ndarray:
    low, high = points.min(axis=0), points.max(axis=0)
    return np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1])
                     for z in (low[2], high[2])])


@pytest.mark.parametrize("seed", range(6))
def test_every_point_of_the_path_is_in_view_and_the_fit_is_tight(seed):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (200, 3)) * rng.uniform(0.2, 10.0, 3) + rng.normal(0, 5, 3)
    camera, target = framing_camera(points)
    np.testing.assert_allclose(target, 0.5 * (points.min(axis=0) + points.max(axis=0)))
    x, y, depth = image_coordinates(points, camera, target)
    assert np.all(depth > 0.0)
    assert np.all(np.abs(x) <= FILL + 1e-9) and np.all(np.abs(y) <= FILL + 1e-9)
    # the nearest camera that holds the box: one of its corners is on the edge of the view
    x, y, _ = image_coordinates(box_corners(points), camera, target)
    assert max(np.abs(x).max(), np.abs(y).max()) == pytest.approx(FILL, abs=1e-9)
    # an oblique top view: 55 degrees above the horizontal, above every point
    offset = camera - target
    assert math.degrees(math.atan2(offset[2], math.hypot(*offset[:2]))) == pytest.approx(55.0)
    assert camera[2] > points[:, 2].max()


def test_the_long_side_of_the_run_lies_across_the_view():
    along_x = np.array([[0.0, 0.0, 0.0], [12.0, 5.0, 1.3]])
    camera, target = framing_camera(along_x)
    assert camera[0] == pytest.approx(target[0]) and camera[1] < target[1]  # from -y
    along_y = along_x[:, [1, 0, 2]]
    camera, target = framing_camera(along_y)
    assert camera[1] == pytest.approx(target[1]) and camera[0] > target[0]  # from +x


def test_non_finite_points_are_left_out_and_none_left_is_an_error():
    path = np.array([[0.0, 0.0, 0.0], [4.0, 1.0, 1.0], [np.nan, 0.0, 0.0], [np.inf, 9.0, 9.0]])
    np.testing.assert_allclose(framing_camera(path)[1], [2.0, 0.5, 0.5])
    with pytest.raises(ValueError, match="no finite point"):
        framing_camera(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="no finite point"):
        framing_camera(np.zeros((0, 3)))


def msgpack_value(data: bytes, i: int = 0):
    """(value, next index) of the MessagePack value at ``data[i]``: the subset Meshcat's
    camera commands use (maps, arrays, strings, float64, small integers, booleans)."""
    tag = data[i]
    if tag <= 0x7F:
        return tag, i + 1
    if 0x80 <= tag <= 0x8F or 0x90 <= tag <= 0x9F or tag == 0xDC:
        if tag == 0xDC:
            n, i = struct.unpack(">H", data[i + 1:i + 3])[0], i + 3
        else:
            n, i = tag & 0x0F, i + 1
        items = []
        for _ in range(2 * n if tag <= 0x8F else n):
            item, i = msgpack_value(data, i)
            items.append(item)
        return (dict(zip(items[::2], items[1::2], strict=True)) if tag <= 0x8F else items), i
    if 0xA0 <= tag <= 0xBF or tag == 0xD9:
        n, i = (tag & 0x1F, i + 1) if tag != 0xD9 else (data[i + 1], i + 2)
        return data[i:i + n].decode(), i + n
    if tag == 0xCB:
        return struct.unpack(">d", data[i + 1:i + 9])[0], i + 9
    if tag in (0xC2, 0xC3):
        return tag == 0xC3, i + 1
    raise ValueError(f"MessagePack tag {tag:#x} not decoded here")


def camera_commands(html: str) -> list[dict]:
    """The viewer commands of a StaticHtml page that address the camera, in order."""
    commands = []
    for blob in re.findall(r'base64,([A-Za-z0-9+/=]+)"', html):
        data = base64.b64decode(blob)
        if len(data) < 512 and (b"/Cameras/" in data or b"set_target" in data):
            commands.append(msgpack_value(data)[0])
    return commands


def z_up(three_js: list[float]) -> np.ndarray:
    """A three.js (y up) position in Drake's z-up world frame: (x, y, z) = (x', -z', y')."""
    x, y, z = three_js
    return np.array([x, -z, y])


def test_the_saved_playback_opens_with_the_camera_on_the_whole_run(tmp_path):
    # A 0.4 x 0.2 x 0.1 m box slides along x at 1 m/s for 2 s: its path spans x in
    # [-0.2, 2.2], y in [-0.1, 0.1], z in [-0.05, 0.05].
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    body = plant.AddRigidBody("slider", SpatialInertia.SolidBoxWithMass(1.0, 0.4, 0.2, 0.1))
    plant.RegisterVisualGeometry(body, RigidTransform(), Box(0.4, 0.2, 0.1), "box",
                                 [0.5, 0.5, 0.5, 1.0])
    joint = plant.AddJoint(PrismaticJoint("x", plant.world_frame(), body.body_frame(),
                                          [1.0, 0.0, 0.0]))
    plant.Finalize()
    playback = Playback(builder, scene_graph)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    joint.set_translation_rate(plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()),
                               1.0)
    simulator.AdvanceTo(2.0)
    html = playback.save(tmp_path / "playback.html").read_text()

    points = playback.extent.points()
    np.testing.assert_allclose(points.min(axis=0), [-0.2, -0.1, -0.05], atol=1e-9)
    np.testing.assert_allclose(points.max(axis=0), [2.2, 0.1, 0.05], atol=1e-9)
    camera, target = framing_camera(points)
    by_type = {(c["type"], c.get("path")): c for c in camera_commands(html)}
    position = by_type[("set_property", "/Cameras/default/rotated/<object>")]
    assert position["property"] == "position"
    np.testing.assert_allclose(z_up(position["value"]), camera, atol=1e-9)
    np.testing.assert_allclose(z_up(by_type[("set_target", None)]["value"]), target, atol=1e-9)
    np.testing.assert_allclose(target, [1.0, 0.0, 0.0], atol=1e-9)
