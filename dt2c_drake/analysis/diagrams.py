"""The built diagrams as Graphviz SVG, one per scenario file of ``diagrams/`` and per servo
(``avs``: no predictor; ``apvs``), written into ``docs/diagrams/`` by ``dt2c diagrams``.

Each SVG carries, in a comment, a fingerprint of the diagram's systems and connections;
``tests/test_diagrams.py`` fails when a committed SVG differs from the diagram the code
builds. Needs Graphviz's ``dot`` (Debian package ``graphviz``).
"""

import dataclasses
import hashlib
import shutil
import subprocess
from pathlib import Path

from pydrake.systems.framework import Diagram

from dt2c_drake.control.pbvs import SERVOS
from dt2c_drake.sim.scenario import DIAGRAMS_DIR, Scenario, load_scenario

SVG_DIR = Path(__file__).resolve().parents[2] / "docs" / "diagrams"
FINGERPRINT_PREFIX = "dt2c-diagram-fingerprint:"


def diagram_fingerprint(diagram: Diagram) -> str:
    """A hash of the diagram's named systems, their ports and every connection."""
    lines = []
    for system in diagram.GetSystems():
        inputs = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
        outputs = [system.get_output_port(i).get_name()
                   for i in range(system.num_output_ports())]
        lines.append(f"{system.get_name()} {type(system).__name__} in={inputs} out={outputs}")
    for (dst, dst_port), (src, src_port) in diagram.connection_map().items():
        lines.append(f"{src.get_name()}.{src.get_output_port(src_port).get_name()} -> "
                     f"{dst.get_name()}.{dst.get_input_port(dst_port).get_name()}")
    return hashlib.sha256("\n".join(sorted(lines)).encode()).hexdigest()[:16]


def diagram_variants() -> dict[str, Scenario]:
    """{svg stem: scenario} for every scenario file and servo."""
    variants = {}
    for path in sorted(DIAGRAMS_DIR.glob("*.yaml")):
        scenario = load_scenario(path)
        for servo in SERVOS:
            strategy = dataclasses.replace(scenario.strategy, servo=servo)
            variants[f"{path.stem}_{servo}"] = dataclasses.replace(scenario, strategy=strategy)
    return variants


def write_svg(diagram: Diagram, path: Path) -> None:
    dot = shutil.which("dot")
    if dot is None:
        raise FileNotFoundError("Graphviz's 'dot' is not installed (apt-get install graphviz)")
    svg = subprocess.run([dot, "-Tsvg"], input=diagram.GetGraphvizString(max_depth=1),
                         capture_output=True, text=True, check=True).stdout
    head, sep, body = svg.partition("<svg")
    path.write_text(f"{head}<!-- {FINGERPRINT_PREFIX} {diagram_fingerprint(diagram)} -->\n"
                    f"{sep}{body}")

