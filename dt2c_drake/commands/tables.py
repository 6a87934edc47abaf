"""``dt2c tables [--check]``: regenerates every results table of README.md and docs/*.md
(the blocks between ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->``) from the
committed ``docs/results/NAME/results.json`` files, as ``docs/results/results.yaml`` says
(:mod:`dt2c_drake.analysis.tables`). ``--check`` writes nothing and exits 1 naming each
stale block.

To refresh a result: run the command the manifest gives for it, copy its ``--out``
folder's ``results.json`` into ``docs/results/NAME/``, then ``dt2c tables``.
"""

import argparse
from pathlib import Path

from dt2c_drake.analysis.tables import REPO_ROOT, display_path, regenerate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c tables", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if a block differs from its results")
    parser.add_argument("--root", default=str(REPO_ROOT),
                        help="the repository's root (default: this package's checkout)")
    args = parser.parse_args(argv)
    updates = regenerate(Path(args.root))
    stale = [(update.path, name) for update in updates for name in update.stale]
    blocks = sum(len(update.blocks) for update in updates)
    if args.check:
        for path, name in stale:
            print(f"{display_path(path)}: block '{name}' is stale (run `dt2c tables`)")
        if not stale:
            print(f"all {blocks} results blocks in {len(updates)} files are up to date")
        return 1 if stale else 0
    for update in updates:
        if update.new != update.old:
            update.path.write_text(update.new)
            print(f"wrote {display_path(update.path)}: {', '.join(update.stale)}")
    print(f"{len(stale)} of {blocks} results blocks in {len(updates)} files changed")
    return 0
