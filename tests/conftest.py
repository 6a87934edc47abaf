"""Hypothesis profiles: ``ci`` (the default) draws the same examples on every run, so that
the suite's verdict does not depend on the run; ``explore`` draws new random examples, ten
times as many (``HYPOTHESIS_PROFILE=explore python -m pytest -q``), to hunt for new ones.

``x_display``: an X display for Drake's RenderEngineGl (camera renderer ``gl``)."""

import os
import shutil
import subprocess
from collections.abc import Iterator

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def x_display() -> Iterator[str]:
    """``$DISPLAY`` if set; else an Xvfb server (``.ci/run`` installs it) started for the
    session, with ``DISPLAY`` pointing at it until the session ends. Skips the test if there
    is neither. Render with it in subprocesses only: the suite renders with VTK, which
    cannot share a process with the GL renderer (dt2c_drake.sim.camera)."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("camera renderer gl: no X display and no Xvfb installed")
    read, write = os.pipe()
    server = subprocess.Popen(  # -displayfd: Xvfb picks a free display and writes its number
        [xvfb, "-displayfd", str(write), "-screen", "0", "640x480x24", "-nolisten", "tcp"],
        pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as pipe:
        number = pipe.readline().strip()
    if not number:
        server.kill()
        pytest.skip("camera renderer gl: Xvfb did not start")
    os.environ["DISPLAY"] = f":{number}"
    try:
        yield os.environ["DISPLAY"]
    finally:
        del os.environ["DISPLAY"]
        server.terminate()
        server.wait()
