"""Meshcat: Drake's built-in server, live (``--meshcat``) and as a saved playback.

A run records every visualizer publish; :meth:`Playback.save` writes one self-contained
HTML file (``Meshcat.StaticHtml``: geometry, textures and the animation inlined) that plays
back in any browser with no server. Meshcat always binds a free port (``port=0`` unless one
is asked for), so tests never clash.
"""

import logging
from pathlib import Path

from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, SceneGraph
from pydrake.systems.framework import DiagramBuilder

log = logging.getLogger(__name__)

# 32 frames per simulated second: smooth playback, small HTML files.
_PUBLISH_PERIOD_S = 1.0 / 32.0


def start_meshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server on ``port`` (None: a free one); prints where to open it."""
    meshcat = Meshcat(port=port if port is not None else 0)
    log.info("Meshcat is at %s", meshcat.web_url())
    return meshcat


class Playback:
    """Adds a recording Meshcat visualizer of ``scene_graph`` to ``builder``."""

    def __init__(self, builder: DiagramBuilder, scene_graph: SceneGraph,
                 meshcat: Meshcat | None = None) -> None:
        live = meshcat is not None  # a served scene moves while recording; a recording only
        self.meshcat = meshcat or start_meshcat()  # does not spend time on that
        params = MeshcatVisualizerParams(publish_period=_PUBLISH_PERIOD_S)
        self.visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph.get_query_output_port(), self.meshcat, params)
        self.visualizer.set_name("meshcat_visualizer")
        self.visualizer.StartRecording(set_transforms_while_recording=live)

    def save(self, filename: str | Path) -> Path:
        """Publishes the recording and writes the self-contained HTML playback."""
        self.visualizer.StopRecording()
        self.visualizer.PublishRecording()
        path = Path(filename)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.meshcat.StaticHtml())
        return path
