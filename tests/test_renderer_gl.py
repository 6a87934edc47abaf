"""The GL renderer (``camera.renderer: gl``, Drake's RenderEngineGl) end to end, each check in
a process of its own: the GL renderer cannot share a process with the VTK renderer that the
rest of the suite uses (dt2c_drake.sim.camera). Needs an X display (``x_display``: Xvfb)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from pydrake.geometry import kHasRenderEngineGl

pytestmark = pytest.mark.skipif(not kHasRenderEngineGl, reason="this Drake has no RenderEngineGl")


def dt2c_in_subprocess(*argv: str) -> None:
    """Runs ``dt2c argv`` in a new Python process (with this one's DISPLAY)."""
    process = subprocess.run([sys.executable, "-m", "dt2c_drake.cli", *argv],
                             capture_output=True, text=True, timeout=300)
    assert process.returncode == 0, process.stderr[-2000:]


@pytest.fixture(scope="module")
def gl_vision(x_display, tmp_path_factory) -> dict:
    path = tmp_path_factory.mktemp("gl") / "vision.json"
    dt2c_in_subprocess("bench", "vision", "--renderer", "gl", "--frames", "2",
                       "--projected", "1", "--json", str(path))
    return json.loads(path.read_text())


def test_gl_renders_the_markers_with_the_same_pixel_convention(gl_vision):
    """With RENDERED_PIXEL_OFFSET_PX the GL corners are unbiased too (the offset was measured
    on VTK's images) and within a pixel of their projections, out to 4.75 m."""
    assert gl_vision["renderer"] == "gl" and gl_vision["width"] == 848
    near = [c for c in gl_vision["cases"] if c["distance_m"] <= 4.75]
    assert all(c["markers_min"] == 4 for c in near)
    assert np.all(np.abs(np.mean([c["corner_bias_px"] for c in near], axis=0)) < 0.1)
    assert max(c["corner_rms_px"] for c in near) < 0.8


def test_gl_renders_a_region_of_interest_as_the_whole_frame(gl_vision):
    """The region around the markers (the camera's principal point moved into it) gives the
    whole frame's markers and corners (float32 rounding apart), as with VTK."""
    assert gl_vision["region_frames"] >= 12
    assert gl_vision["region_same_markers"] == gl_vision["region_frames"]
    assert gl_vision["region_corner_max_diff_px"] < 1e-3


@pytest.mark.parametrize("distance, angle, pos_pct, rot_deg", [
    (1.0, 0.0, 0.5, 1.0),
    (2.5, 45.0, 0.5, 1.5),
    (4.75, 45.0, 1.0, 6.0),
])
def test_gl_pose_accuracy(gl_vision, distance, angle, pos_pct, rot_deg):
    """One frame's board pose: the bounds of the VTK images' test (test_vision)."""
    (case,) = [c for c in gl_vision["cases"]
               if (c["distance_m"], c["angle_deg"]) == (distance, angle)]
    assert case["board_frames"] == 2
    assert case["board_position_pct_median"] < pos_pct
    assert case["board_rotation_deg_median"] < rot_deg


@pytest.mark.slow
def test_run_command_with_the_gl_renderer_detects_the_target(x_display, tmp_path):
    """Seed 3 of the paper's start (4.75 m, straight on): on GL's images the board's two
    IPPE poses fit alike with normals 30.5 degrees apart; the detector takes their midpoint
    (rejecting such frames instead would reject every frame of the first 5.3 s)."""
    out = tmp_path / "run"
    dt2c_in_subprocess("run", "dynamic_target", "--strategy", "avs+dt2c", "--renderer", "gl",
                       "--seed", "3", "--duration", "1.0", "--out", str(out))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["camera"] == "rendered" and summary["renderer"] == "gl"
    assert summary["error"] is None and summary["lost_max_s"] < 0.2
    with np.load(out / "timeseries.npz") as log:
        assert np.mean(log["detection_valid"][log["t"] > 0.1]) > 0.9
        assert np.max(log["markers_used"]) == 4
