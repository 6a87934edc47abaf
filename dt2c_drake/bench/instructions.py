"""``dt2c bench instructions``: the instructions of whole-body controller steps, counted by
callgrind: a figure the host's load cannot move, for A/Bs too small for wall time.

Runs :func:`dt2c_drake.bench.controller.run`'s closed loop for one controller under
``valgrind --tool=callgrind`` with collection and instrumentation off, and turns collection
on only inside ``WholeBodyQp.step`` for the timed steps [``--first``, ``--first`` +
``--count``): the total is the instructions of those steps alone (the interpreter, numpy,
Drake, ProxQP), printed per step. By default with the collision dampers, near the board
(``dt2c bench controller --collision``'s case; ``--closing``: the target then closing in;
``--no-collision``: without them). ``PYTHONHASHSEED=0``, so that two runs of one code
count the same. Collection is toggled by callgrind's client requests, through a C shim of
two functions compiled at first use (needs ``cc`` and valgrind's headers) into
``~/.cache/dt2c_drake``.
"""

import argparse
import ctypes
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from dt2c_drake.bench.controller import run
from dt2c_drake.control.policies import CONTROLLERS

_SHIM = """#include <valgrind/callgrind.h>
void dt2c_toggle_collect(void) { CALLGRIND_TOGGLE_COLLECT; }
void dt2c_start_instrumentation(void) { CALLGRIND_START_INSTRUMENTATION; }
"""
_RESULT = "dt2c-bench-instructions: "  # the counted child's result line on stdout


def shim() -> ctypes.CDLL:
    """The client-request shim, compiled once per version of its source into the cache
    folder (``$XDG_CACHE_HOME`` or ``~/.cache``, then ``dt2c_drake``)."""
    folder = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dt2c_drake"
    library = folder / f"callgrind_shim_{hashlib.sha256(_SHIM.encode()).hexdigest()[:12]}.so"
    if not library.exists():
        compiler = shutil.which("cc") or shutil.which("gcc")
        if compiler is None:
            raise OSError("no C compiler (cc or gcc) on PATH: the callgrind shim needs one")
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as scratch:
            source, built = Path(scratch) / "shim.c", Path(scratch) / "shim.so"
            source.write_text(_SHIM)
            done = subprocess.run([compiler, "-shared", "-fPIC", "-O2", "-o", str(built),
                                   str(source)], capture_output=True, text=True)
            if done.returncode:
                raise OSError(f"{compiler} could not build the callgrind shim (valgrind's "
                              f"headers, valgrind/callgrind.h, missing?): "
                              f"{done.stderr.strip()}")
            os.replace(built, library)  # whole or not at all, for a concurrent run
    return ctypes.CDLL(str(library))


def count(controller: str, first: int, steps: int, collision: bool = True,
          closing: bool = False, toggle: Callable[[], None] | None = None
          ) -> dict[str, float]:
    """Runs the benchmark's loop to timed step ``first + steps`` with ``toggle`` called
    around each of the steps [first, first + steps) (None: the shim's collection toggle,
    instrumentation started at the first of them); returns how many of them had a collision
    damper's row active."""
    if toggle is None:
        library = shim()
        started = False

        def toggle() -> None:
            nonlocal started
            if not started:  # instrumented only from the first counted step on: faster
                library.dt2c_start_instrumentation()
                started = True
            library.dt2c_toggle_collect()

    r = run(controller, first + steps, collision=collision, closing=closing, collect=toggle,
            collect_steps=range(first, first + steps))
    return {"rows_active_steps": r["collected_rows_active_steps"]}


def collected(callgrind_out: Path) -> int:
    """The instructions a callgrind output file records (its ``summary:`` line)."""
    for line in callgrind_out.read_text().splitlines():
        if line.startswith("summary:"):
            return int(line.split()[1])
    raise ValueError(f"{callgrind_out}: no 'summary:' line (not a callgrind output file?)")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(prog="dt2c bench instructions",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--controller", choices=CONTROLLERS, default="dt2c")
    parser.add_argument("--first", type=int, default=5000,
                        help="the first counted step (of the timed ones)")
    parser.add_argument("--count", type=int, default=500, help="steps counted")
    parser.add_argument("--no-collision", action="store_true",
                        help="without the collision dampers (the far goal)")
    parser.add_argument("--closing", action="store_true",
                        help="the target closing in (the dampers' guard steps)")
    parser.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    parser.add_argument("--counted", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.first < 0 or args.count < 1:
        parser.error("--first must be >= 0 and --count >= 1")
    if args.closing and args.no_collision:
        parser.error("--closing needs the collision dampers")
    if args.counted:  # the child, under callgrind
        figures = count(args.controller, args.first, args.count, not args.no_collision,
                        args.closing)
        print(_RESULT + json.dumps(figures))
        return 0
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        raise OSError("valgrind is not on PATH (Debian: apt-get install valgrind)")
    shim()  # built here, so that a missing compiler fails before the long run
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "callgrind.out"
        child = subprocess.run(
            [valgrind, "--tool=callgrind", "--collect-atstart=no", "--instr-atstart=no",
             f"--callgrind-out-file={out}", sys.executable, "-m", "dt2c_drake.cli", "bench",
             "instructions", *argv, "--counted"],
            env={**os.environ, "PYTHONHASHSEED": "0"}, capture_output=True, text=True)
        lines = [line for line in child.stdout.splitlines() if line.startswith(_RESULT)]
        if child.returncode or not lines:
            raise OSError(f"the counted run failed (exit {child.returncode}): "
                          f"{child.stderr.strip()[-2000:]}")
        figures = json.loads(lines[-1].removeprefix(_RESULT))
        total = collected(out)
    case = ("without the dampers" if args.no_collision else
            "the dampers on, the target closing in" if args.closing else
            "the dampers on, the board still")
    figures.update(instructions=total, instructions_per_step=total / args.count,
                   controller=args.controller, first=args.first, count=args.count, case=case)
    print(f"{args.controller}, {case}: steps {args.first}-{args.first + args.count - 1} "
          f"({figures['rows_active_steps']:.0f} with a damper's row active): "
          f"{total / args.count / 1e3:.1f} k instructions per step ({total} in all)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    return 0
