"""``dt2c diagrams``: writes each built diagram as Graphviz SVG into ``docs/diagrams/``
(:mod:`dt2c_drake.analysis.diagrams`; a test fails when a committed SVG is stale)."""

import argparse
from pathlib import Path

from dt2c_drake.analysis.diagrams import SVG_DIR, diagram_variants, write_svg
from dt2c_drake.experiment import build_experiment


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c diagrams", description=__doc__)
    parser.add_argument("--out", default=str(SVG_DIR), help="folder for the SVG files")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for stem, scenario in diagram_variants().items():
        write_svg(build_experiment(scenario).diagram, out / f"{stem}.svg")
        print(f"wrote {out / stem}.svg")
    return 0
