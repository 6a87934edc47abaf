"""The four-ArUco marker layout of the target, and the marker textures.

``models/husky_target/markers.yaml`` is the one place the layout lives: the target model
(:mod:`dt2c_drake.models`) places the textured markers from it and the detector reads the
same object points from it. Textures are generated with OpenCV on first use into a cache
folder (``$DT2C_CACHE`` or ``~/.cache/dt2c_drake``), keyed by the layout, as OBJ + MTL + PNG
so that both renderers (VTK, GL) and Meshcat show them. The PNG is RGB, not grey: Drake's
RenderEngineGl ignores a one-channel texture (the markers render white); VTK renders the
RGB and the grey texture to identical images (measured).
"""

import dataclasses
import functools
import hashlib
import os
from pathlib import Path

import cv2
import numpy as np

from dt2c_drake.config import ConfigError, load_typed

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
MARKER_LAYOUT_FILE = MODELS_DIR / "husky_target" / "markers.yaml"

# Pixels per marker cell in the generated textures (crisp edges under linear filtering).
_PIXELS_PER_CELL = 64
_TEXTURE_FORMAT = "rgb"  # in the cache key: a changed format regenerates the textures


@dataclasses.dataclass
class MarkerSpec:
    id: int = -1
    centre_T: list[float] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class MarkerLayout:
    """ArUco dictionary, marker edge length and marker centres on the board, in {T}."""

    dictionary: str = ""
    edge_m: float = 0.0
    markers: list[MarkerSpec] = dataclasses.field(default_factory=list)

    @property
    def ids(self) -> list[int]:
        return [m.id for m in self.markers]

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def p_TM(self, marker_id: int) -> np.ndarray:
        """The centre of marker ``marker_id`` in {T} (on the board plane, z = 0)."""
        for m in self.markers:
            if m.id == marker_id:
                return np.array([m.centre_T[0], m.centre_T[1], 0.0])
        raise KeyError(f"marker id {marker_id} is not in the layout (ids {self.ids})")

    def centres_T(self) -> np.ndarray:
        """The markers' centres in {T} (markers x 3, in the order of ``markers``; z = 0)."""
        return np.array([[m.centre_T[0], m.centre_T[1], 0.0] for m in self.markers])

    def corners_M(self) -> np.ndarray:
        """A marker's corners in its own frame, OpenCV order (TL, TR, BR, BL), 4x3."""
        h = self.edge_m / 2
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def corners_T(self, marker_id: int) -> np.ndarray:
        """The corners of marker ``marker_id`` in {T}, OpenCV order, 4x3."""
        return self.corners_M() + self.p_TM(marker_id)

    def validate(self, source: str) -> None:
        try:
            self.aruco_dictionary()
        except AttributeError as exc:
            raise ConfigError(f"{source}: key 'dictionary': unknown ArUco dictionary "
                              f"{self.dictionary!r}") from exc
        if self.edge_m <= 0:
            raise ConfigError(f"{source}: key 'edge_m': must be positive, got {self.edge_m}")
        if len(set(self.ids)) != len(self.ids) or not self.ids:
            raise ConfigError(f"{source}: key 'markers': ids must be unique, got {self.ids}")
        for i, m in enumerate(self.markers):
            if len(m.centre_T) != 2:
                raise ConfigError(f"{source}: key 'markers[{i}].centre_T': expected [x, y]")


def load_marker_layout(filename: str | Path = MARKER_LAYOUT_FILE) -> MarkerLayout:
    return load_typed(MarkerLayout, filename)


@functools.cache
def marker_layout() -> MarkerLayout:
    """The project's marker layout (models/husky_target/markers.yaml), loaded once."""
    return load_marker_layout()


def marker_image(layout: MarkerLayout, marker_id: int) -> np.ndarray:
    """The marker's image (black border included), grey uint8, from OpenCV."""
    cells = layout.aruco_dictionary().markerSize + 2
    return cv2.aruco.generateImageMarker(layout.aruco_dictionary(), marker_id,
                                         cells * _PIXELS_PER_CELL)


def cache_dir() -> Path:
    return Path(os.environ.get("DT2C_CACHE", Path.home() / ".cache" / "dt2c_drake"))


def marker_meshes(layout: MarkerLayout) -> dict[int, Path]:
    """Writes (once) and returns an OBJ per marker id: a square of side ``edge_m`` in the
    marker's xy plane facing +z, centred at its origin, textured with the marker image."""
    key = hashlib.sha1(repr((layout.dictionary, layout.edge_m, layout.ids, _PIXELS_PER_CELL,
                             _TEXTURE_FORMAT)).encode()).hexdigest()[:12]
    folder = cache_dir() / f"markers_{key}"
    folder.mkdir(parents=True, exist_ok=True)
    h = layout.edge_m / 2
    paths = {}
    for marker_id in layout.ids:
        stem = f"aruco_{marker_id}"
        obj = folder / f"{stem}.obj"
        if not obj.exists():
            cv2.imwrite(str(folder / f"{stem}.png"),
                        cv2.cvtColor(marker_image(layout, marker_id), cv2.COLOR_GRAY2BGR))
            (folder / f"{stem}.mtl").write_text(
                f"newmtl {stem}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {stem}.png\n")
            tmp = folder / f"{stem}.obj.tmp"
            tmp.write_text(
                f"mtllib {stem}.mtl\n"
                f"v {-h} {-h} 0\nv {h} {-h} 0\nv {h} {h} 0\nv {-h} {h} 0\n"
                "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
                f"usemtl {stem}\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
            tmp.replace(obj)  # atomic: parallel runs never read a half-written mesh
        paths[marker_id] = obj
    return paths
