"""``dt2c plot visibility LABEL=RUN_DIR ...``: why runs see the target or lose it, side by
side (``report.plot_visibility``: bearing of {T}, board viewing angle, markers used, the
reference's scale against time), from the ``timeseries.npz`` of ``dt2c run`` folders (or
an ``.npz`` itself, e.g. one of ``dt2c benchmark``'s ``runs/``).

    dt2c plot visibility exact=out/a slack_box=out/b --out docs/figures/visibility.png
"""

import argparse
from pathlib import Path

import numpy as np

from dt2c_drake.analysis.report import plot_visibility
from dt2c_drake.commands.compare import labelled_paths


def load_log(source: Path) -> dict[str, np.ndarray]:
    """A run's log from a ``dt2c run`` folder or an ``.npz`` (a clear ValueError if none)."""
    path = source / "timeseries.npz" if source.is_dir() else source
    try:
        with np.load(path) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read a run's time series ({exc})") from exc


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c plot visibility", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", metavar="LABEL=PATH",
                        help="a label and a dt2c run folder or .npz")
    parser.add_argument("--title", help="the figure's title")
    parser.add_argument("--out", type=Path, default=Path("visibility.png"),
                        help="output PNG (default: %(default)s)")
    args = parser.parse_args(argv)
    logs = {label: load_log(path) for label, path in labelled_paths(args.runs).items()}
    print(f"wrote {plot_visibility(logs, args.out, args.title)}")
    return 0
