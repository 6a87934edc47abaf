"""The ``dt2c`` console script: one subcommand per module of :mod:`dt2c_drake.commands`
(experiments) or :mod:`dt2c_drake.bench` (benchmarks, profile).

Each module has ``main(argv) -> int`` and is imported only when its command runs, so that
``dt2c --help`` is instant. ``dt2c <command> --help`` describes each one.
"""

import importlib
import logging
import sys

from dt2c_drake.config import ConfigError

# command words -> (module, one-line summary)
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("run",): ("commands.run", "one experiment run: summary, time series, plots, playback"),
    ("benchmark",): ("commands.benchmark", "the paper's four-strategy comparison (Table IV)"),
    ("sweep",): ("commands.sweep",
                  "success rate against the target's peak speed (beyond the paper)"),
    ("study",): ("commands.study", "where each controller loses the target, and why"),
    ("recovery",): ("commands.recovery", "target-loss recovery against stop through an "
                    "occlusion during the turn"),
    ("stress",): ("commands.stress", "fault-injection campaign of randomized runs, invariants "
                  "checked"),
    ("prediction",): ("commands.prediction", "APVS against IPVS: prediction errors 0.1-0.5 s "
                      "ahead and the closed loop, from benchmark and study runs"),
    ("profile",): ("bench.profile", "where a simulated second goes, per stage"),
    ("compare",): ("commands.compare", "several benchmarks' Table IVs side by side (the A/Bs)"),
    ("diagrams",): ("commands.diagrams",
                    "write each built diagram as Graphviz SVG into docs/diagrams/"),
    ("tables",): ("commands.tables", "regenerate README's and docs/' results tables from "
                  "docs/results/ (--check)"),
    ("bench", "controller"): ("bench.controller", "time per DT2C / HMC controller step"),
    ("bench", "vision"): ("bench.vision", "detector accuracy, detector and render time"),
    ("bench", "plant"): ("bench.plant", "measured step responses of the simulated robot"),
    ("bench", "speed"): ("bench.speed", "real-time factor of repeated runs: median and range"),
    ("bench", "instructions"): ("bench.instructions", "instructions per controller step, "
                                "counted by callgrind (needs valgrind)"),
    ("plot", "visibility"): ("commands.plot_visibility", "bearing, viewing angle, markers and the "
                             "reference's scale of runs against time"),
    ("plot", "gains"): ("commands.plot_gains",
                        "draw the adaptive PBVS gains like the paper's Fig. 2"),
}


def _usage() -> str:
    lines = ["usage: dt2c <command> [options]   (dt2c <command> --help for its options)", "",
             "commands:"]
    for words, (_, summary) in COMMANDS.items():
        lines.append(f"  {' '.join(words):22s} {summary}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for words, (module, _) in sorted(COMMANDS.items(), key=lambda kv: -len(kv[0])):
        if tuple(argv[: len(words)]) == words:
            command = importlib.import_module(f"dt2c_drake.{module}")
            try:
                return int(command.main(argv[len(words):]) or 0)
            except (ConfigError, ValueError, OSError) as exc:  # OSError: a file or folder
                print(f"dt2c {' '.join(words)}: error: {exc}", file=sys.stderr)
                return 2
    if argv and argv[0] not in ("-h", "--help"):
        print(f"dt2c: unknown command {' '.join(argv)!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    print(_usage())
    return 0


if __name__ == "__main__":
    sys.exit(main())
