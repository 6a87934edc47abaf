"""``dt2c compare LABEL=DIR ...``: the Table IVs of several ``dt2c benchmark`` folders side by
side, one row per folder and strategy: successes, the settling-time RMSEs of position and yaw
(Table IV's; "settled at 0 s" where a metric starts within tolerance) and the whole-run RMSEs,
from each folder's ``results.json`` (the A/Bs of ``docs/comparison.md`` are printed by it).

    dt2c compare defaults=out/ab/defaults slack_box=out/ab/slack_box [--out FILE.md]
"""

import argparse
import json
from pathlib import Path

from dt2c_drake.analysis.report import comparison_table


def labelled_paths(items: list[str]) -> dict[str, Path]:
    """``LABEL=PATH`` arguments as {label: path}; a ValueError naming a malformed one."""
    paths = {}
    for item in items:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise ValueError(f"{item!r}: expected LABEL=PATH")
        paths[label] = Path(path)
    return paths


def load_results(folders: dict[str, Path]) -> dict[str, dict]:
    """Each folder's ``results.json`` (label -> its content); a missing or unreadable file
    is a ValueError naming it."""
    loaded = {}
    for label, folder in folders.items():
        path = Path(folder) / "results.json"
        try:
            loaded[label] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: cannot read a benchmark's results ({exc})") from exc
    return loaded


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c compare", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", metavar="LABEL=DIR",
                        help="a label and a dt2c benchmark output folder")
    parser.add_argument("--out", help="also write the table to this file")
    args = parser.parse_args(argv)
    table = comparison_table(load_results(labelled_paths(args.folders)))
    print(table, end="")
    if args.out:
        Path(args.out).write_text(table)
    return 0
