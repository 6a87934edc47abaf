"""The benchmark's files (``dt2c benchmark``): each run saved as it finishes, and the
results and tables of the runs saved.

In ``out``: ``runs/<strategy>_seed<k>.json`` (the run's summary) and ``.npz`` (its log);
``results.json`` (``complete``, the ``overrides`` and the :func:`strategy_table` of the runs),
``table.md`` (:func:`markdown_report`) and ``strategies.png`` (one run per strategy, the
lowest seed).
"""

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dt2c_drake.analysis.metrics import RunErrors, pose_errors, strategy_table
from dt2c_drake.analysis.report import markdown_report, plot_strategies


def save_run(folder: Path, summary: dict, log: dict[str, np.ndarray]) -> None:
    """Saves one run's summary and log into ``folder`` (``runs/``)."""
    stem = f"{summary['strategy']}_seed{summary['seed']}"
    np.savez_compressed(folder / f"{stem}.npz", **log)
    (folder / f"{stem}.json").write_text(json.dumps(summary, indent=2))


def load_finished_runs(folder: Path) -> tuple[dict[str, list[RunErrors]], dict[str, dict]]:
    """The runs saved in ``folder``: errors per strategy and one log per strategy (lowest
    seed) for the figure."""
    runs: dict[str, list[RunErrors]] = {}
    representative: dict[str, tuple[int, dict]] = {}
    for path in sorted(folder.glob("*.json")):
        summary = json.loads(path.read_text())
        with np.load(path.with_suffix(".npz")) as data:
            log = {k: data[k] for k in data.files}
        strategy = summary["strategy"]
        runs.setdefault(strategy, []).append(
            RunErrors(t=log["t"], errors=pose_errors(log), success=bool(summary["success"])))
        if strategy not in representative or summary["seed"] < representative[strategy][0]:
            representative[strategy] = (summary["seed"], log)
    return runs, {s: log for s, (_, log) in representative.items()}


def write_report(out: Path, strategies: list[str], complete: bool,
                 overrides: Sequence[str] = ()) -> dict:
    """Writes ``results.json``, ``table.md`` and ``strategies.png`` of the runs saved in
    ``out / "runs"`` (of ``strategies``, in their order); returns the table."""
    runs, representative = load_finished_runs(out / "runs")
    table = strategy_table({s: runs[s] for s in strategies if s in runs})
    results = {"complete": complete, "overrides": list(overrides), **table}
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "table.md").write_text(markdown_report(table))
    if representative:
        plot_strategies({s: representative[s] for s in strategies if s in representative},
                        out / "strategies.png")
    return table
