"""Tables and figures of Sec. VI: Table IV in Markdown, Figs. 3 and 5, a peak-speed sweep,
the study's success maps.

Figures are bare matplotlib ``Figure`` objects saved as PNG with Agg: no display, no pyplot
state, safe in worker processes.
"""

from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from dt2c_drake.analysis.loss import FAILURE_CAUSES, bearing_deg, board_view_angle_deg
from dt2c_drake.analysis.metrics import METRICS, Log, pose_errors
from dt2c_drake.params import paper_params
from dt2c_drake.perception.config import vision_config

# Table IV's column titles per metric.
_COLUMN_TITLES = {
    "position_m": ("Euclidean Distance Error", "m"),
    "roll_deg": ("Roll Error", "deg"),
    "pitch_deg": ("Pitch Error", "deg"),
    "yaw_deg": ("Yaw Error", "deg"),
}
# Which statistics of a metric entry (metrics.strategy_table) a table shows.
_TABLE_KINDS = {
    "settling": ("mean", "sd"),
    "whole_run": ("whole_run_mean", "whole_run_sd"),
}


# Table IV's cell for a metric within tolerance from the first sample of every successful
# run: its settling time is 0 and there is no approach to take an RMSE of.
SETTLED_AT_START = "settled at 0 s"


# How the tables and figures write each part of a strategy's name (else: upper case).
_DISPLAY = {"vdt2c": "vDT2C"}


def display_name(strategy: str) -> str:
    """'apvs+dt2c' -> 'APVS + DT2C', 'apvs+vdt2c' -> 'APVS + vDT2C'."""
    parts = (part.strip() for part in strategy.split("+"))
    return " + ".join(_DISPLAY.get(part, part.upper()) for part in parts)


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:.3f}" if abs(x) >= 0.1 or x == 0.0 else f"{x:.3g}"


def _markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def markdown_table(table: Mapping[str, Mapping[str, Any]], kind: str = "settling") -> str:
    """Table IV's layout for a :func:`dt2c_drake.analysis.metrics.strategy_table` result.

    ``kind="settling"``: the RMSE up to the settling time (Table IV; a metric settled from
    the first sample shows :data:`SETTLED_AT_START`); ``"whole_run"``: the whole-run RMSE.
    Means and SDs are over successful runs; "-" where there is none.
    """
    if kind not in _TABLE_KINDS:
        raise ValueError(f"markdown_table kind must be one of {sorted(_TABLE_KINDS)}, got {kind!r}")
    mean_key, sd_key = _TABLE_KINDS[kind]
    header = ["Strategy", "Success Rate"]
    for metric in METRICS:
        title, unit = _COLUMN_TITLES[metric]
        header += [f"Mean RMSE ({title}) [{unit}]", f"RMSE SD ({title}) [{unit}]"]
    rows = []
    for strategy, entry in table.items():
        row = [display_name(strategy), f"{entry['successes']}/{entry['runs']}"]
        for metric in METRICS:
            if kind == "settling" and entry[metric].get("settled_at_start"):
                row += [SETTLED_AT_START, "-"]
            else:
                row += [_fmt(entry[metric][mean_key]), _fmt(entry[metric][sd_key])]
        rows.append(row)
    return _markdown(header, rows)


def settling_markdown_table(table: Mapping[str, Mapping[str, Any]]) -> str:
    """The settling time [s] per strategy and metric (over successful runs; "-" if none)."""
    header = ["Strategy"] + [f"Settling time ({_COLUMN_TITLES[m][0]}) [s]" for m in METRICS]
    rows = [[display_name(s)] + [_fmt(e[m]["settling_time_s"]) for m in METRICS]
            for s, e in table.items()]
    return _markdown(header, rows)


def markdown_report(table: Mapping[str, Mapping[str, Any]]) -> str:
    """Table IV (RMSE up to the settling time), the whole-run RMSEs and the settling times."""
    return "\n".join([
        "RMSE from t = 0 up to the settling time (Table IV):\n",
        markdown_table(table, "settling"),
        "Whole-run RMSE:\n",
        markdown_table(table, "whole_run"),
        "Settling times:\n",
        settling_markdown_table(table),
    ])


_COMPARISON_COLUMNS = ("Variant", "Strategy", "Success", "RMSE e_p* to settling [m]",
                       "RMSE yaw to settling [deg]", "RMSE e_p* whole run [m]",
                       "RMSE yaw whole run [deg]")


def comparison_table(results_by_label: Mapping[str, Mapping[str, Any]]) -> str:
    """Several benchmarks' results (label -> a ``results.json``'s content) side by side, a
    row per label and strategy: successes, the RMSEs of position and yaw to the settling
    time (Table IV's; :data:`SETTLED_AT_START` where due) and over the whole run (all runs,
    failed ones too)."""
    def settling(entry: Mapping[str, Any]) -> str:
        return SETTLED_AT_START if entry.get("settled_at_start") else _fmt(entry["mean"])

    rows = []
    for label, results in results_by_label.items():
        for strategy, entry in results.items():
            if not isinstance(entry, Mapping) or "runs" not in entry:
                continue  # "complete", "overrides"
            position, yaw = entry["position_m"], entry["yaw_deg"]
            rows.append([label, display_name(strategy), f"{entry['successes']}/{entry['runs']}",
                         settling(position), settling(yaw),
                         _fmt(position["whole_run_all_mean"]), _fmt(yaw["whole_run_all_mean"])])
    return _markdown(_COMPARISON_COLUMNS, rows)


def _figure() -> tuple[Figure, Axes, Axes, Axes]:
    fig = Figure(figsize=(13, 5.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.3))
    ax_path = fig.add_subplot(grid[:, 0])
    ax_pos = fig.add_subplot(grid[0, 1])
    ax_yaw = fig.add_subplot(grid[1, 1], sharex=ax_pos)
    ax_path.set(title="(A) top view", xlabel="x [m]", ylabel="y [m]")
    ax_path.set_aspect("equal", adjustable="datalim")  # keep the panel's size for any path
    ax_pos.set(title=r"(B) Euclidean position error $e_p^*$", ylabel=r"$e_p^*$ [m]")
    ax_yaw.set(title=r"(C) yaw error $e_\psi^*$", xlabel="t [s]", ylabel=r"$e_\psi^*$ [deg]")
    for ax in (ax_path, ax_pos, ax_yaw):
        ax.grid(True, alpha=0.3)
    return fig, ax_path, ax_pos, ax_yaw


def _path(ax: Axes, xy: np.ndarray, color: str, style: str, width: float) -> None:
    ax.plot(xy[:, 0], xy[:, 1], style, color=color, lw=width)
    ax.plot(xy[0, 0], xy[0, 1], "o", color=color, ms=6, mfc="none")
    ax.plot(xy[-1, 0], xy[-1, 1], "s", color=color, ms=6)


def _positions(log: Log, key: str) -> np.ndarray:
    if key not in log:
        raise ValueError(f"run log has no '{key}' (keys: {sorted(log.keys())})")
    xyz = np.asarray(log[key], dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"run log '{key}' has shape {xyz.shape}, expected (K, 3)")
    return xyz


def _draw_run(axes: tuple[Axes, Axes, Axes], log: Log, color: str, label: str | None,
              vehicle_color: str) -> None:
    ax_path, ax_pos, ax_yaw = axes
    _path(ax_path, _positions(log, "p_WB"), color, "-", 1.5)
    _path(ax_path, _positions(log, "p_WC"), color, "--", 1.0)
    _path(ax_path, _positions(log, "p_WV"), vehicle_color, ":", 1.5)
    e = pose_errors(log)  # validates t and the poses
    t = np.asarray(log["t"], dtype=float)
    ax_pos.plot(t, e["position_m"], color=color, label=label)
    ax_yaw.plot(t, e["yaw_deg"], color=color, label=label)


def _path_legend(ax: Axes, robot_color: str) -> None:
    handles = [
        Line2D([], [], color=robot_color, ls="-", label="robot base"),
        Line2D([], [], color=robot_color, ls="--", label="camera {C}"),
        Line2D([], [], color="k", ls=":", label="target vehicle"),
        Line2D([], [], color="k", ls="", marker="o", mfc="none", label="start"),
        Line2D([], [], color="k", ls="", marker="s", label="end"),
    ]
    ax.legend(handles=handles, loc="best", fontsize="small")


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def plot_run(log: Log, path: str | Path, title: str | None = None) -> Path:
    """One run as in Fig. 3: (A) top-view paths of the robot base, the camera and the target
    vehicle (``p_WB``, ``p_WC``, ``p_WV``; start o, end square), (B) e_p*, (C) yaw error."""
    fig, *axes = _figure()
    _draw_run(tuple(axes), log, "C0", None, "k")
    _path_legend(axes[0], "C0")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_visibility(logs: Mapping[str, Log], path: str | Path, title: str | None = None
                    ) -> Path:
    """Why a run sees the target or not, one line per run (label -> log) against time:
    (A) the bearing of {T} off the optical axis (the image's half-widths dashed), (B) the
    board's viewing angle (the projected camera's limit dashed), (C) the markers the detector
    used, (D) the factor the controller scaled its reference by (``reference_scale``, 1:
    none; left out of a log without it)."""
    if not logs:
        raise ValueError("plot_visibility needs at least one run's log")
    config = vision_config()
    fig = Figure(figsize=(10, 8), layout="constrained")
    ax_bearing, ax_view, ax_markers, ax_scale = fig.subplots(4, 1, sharex=True)
    for i, (label, log) in enumerate(logs.items()):
        t = np.asarray(log["t"], dtype=float)
        ax_bearing.plot(t, bearing_deg(log["p_WC"], log["R_WC"], log["p_WT"]), f"C{i}",
                        label=label)
        ax_view.plot(t, board_view_angle_deg(log["p_WC"], log["p_WT"], log["R_WT"]), f"C{i}")
        ax_markers.plot(t, log["markers_used"], f"C{i}", drawstyle="steps-post")
        if "reference_scale" in log:
            ax_scale.plot(t, log["reference_scale"], f"C{i}")
    camera = config.camera
    half_x = camera.fov_x_deg / 2.0
    half_y = np.degrees(np.arctan(np.tan(np.radians(half_x)) * camera.height / camera.width))
    for half in (half_x, half_y):
        ax_bearing.axhline(half, color="0.6", ls="--", lw=1.0)
    ax_view.axhline(config.projected.max_view_angle_deg, color="0.6", ls="--", lw=1.0)
    ax_bearing.set(ylabel="bearing of {T} [deg]", title="(A) target off the optical axis")
    ax_view.set(ylabel="viewing angle [deg]", title="(B) board normal against line of sight")
    ax_markers.set(ylabel="markers used", title="(C) detector", ylim=(-0.2, 4.2))
    ax_scale.set(ylabel="reference scale", xlabel="t [s]", ylim=(0.0, 1.05),
                 title="(D) factor of B_v_E realised by the QP (1: as given)")
    for ax in (ax_bearing, ax_view, ax_markers, ax_scale):
        ax.grid(True, alpha=0.3)
    ax_bearing.legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_strategies(logs_by_strategy: Mapping[str, Log], path: str | Path,
                    title: str | None = None) -> Path:
    """One representative run per strategy overlaid, as in Fig. 5 (panels as :func:`plot_run`;
    one colour per strategy, the target vehicle's paths in black)."""
    if not logs_by_strategy:
        raise ValueError("plot_strategies needs at least one strategy's run")
    fig, *axes = _figure()
    for i, (strategy, log) in enumerate(logs_by_strategy.items()):
        _draw_run(tuple(axes), log, f"C{i}", display_name(strategy), "k")
    _path_legend(axes[0], "0.4")
    axes[1].legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _sweep_rates(results: Sequence[Mapping[str, Any]]) -> dict[str, list[tuple[float, float]]]:
    """{strategy: [(peak speed, success rate), ...] sorted by speed}."""
    outcomes: dict[str, dict[float, list[bool]]] = defaultdict(lambda: defaultdict(list))
    for i, r in enumerate(results):
        missing = [k for k in ("strategy", "peak_speed", "success") if k not in r]
        if missing:
            raise ValueError(f"sweep result {i} has no {missing}: {dict(r)}")
        outcomes[str(r["strategy"])][float(r["peak_speed"])].append(bool(r["success"]))
    return {s: [(v, float(np.mean(by_speed[v]))) for v in sorted(by_speed)]
            for s, by_speed in outcomes.items()}


def plot_sweep(results: Sequence[Mapping[str, Any]], path: str | Path,
               title: str | None = None) -> Path:
    """Success rate against the target's peak speed, one line per strategy.

    ``results``: one dict per run, ``{"strategy", "peak_speed" [m/s], "success"}``. The paper's
    peak speed (Sec. VI) is marked.
    """
    if not results:
        raise ValueError("plot_sweep needs at least one result")
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for strategy, rates in _sweep_rates(results).items():
        speeds, rate = zip(*rates, strict=True)
        ax.plot(speeds, rate, "o-", label=display_name(strategy))
    ax.axvline(paper_params().experiments.dynamic_peak_speed_mps, color="0.6", ls="--", lw=1.0,
               label="paper's peak speed")
    ax.set(xlabel="target peak speed [m/s]", ylabel="success rate", ylim=(-0.05, 1.05),
           title=title or "success rate against target peak speed")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)


# The study maps' tile colours: a success, each failure cause, a run not (yet) done.
STUDY_COLOURS = {
    "success": "#43a047",
    "left_fov": "#e53935",
    "too_oblique": "#fb8c00",
    "too_small_or_far": "#8e24aa",
    "undetected_while_visible": "#fdd835",
    "qp_failure": "#1e88e5",
    "never_converged": "#6d4c41",
    "simulation_error": "#000000",
    "not run": "#eeeeee",
}


def _outcome(record: Mapping[str, Any]) -> str:
    return "success" if record["success"] else str(record["failure_cause"])


def plot_study_maps(records: Sequence[Mapping[str, Any]], grid: Mapping[str, Sequence[Any]],
                    path: str | Path, title: str | None = None) -> Path:
    """The study's success maps: one panel per peak speed (rows) and strategy (columns), the
    arc's angle phi across and its radius r up, each cell split into one tile per run (the
    turning sides across, the seeds down) coloured by its outcome (:data:`STUDY_COLOURS`).

    ``records``: one dict per run with ``strategy``, ``peak_speed``, ``turn_deg``,
    ``radius_m``, ``side``, ``seed``, ``success`` and ``failure_cause``; ``grid``: the axes'
    values, ``speeds_mps``, ``turns_deg``, ``radii_m``, ``sides``, ``seeds``, ``strategies``
    (a run of the grid without a record: "not run")."""
    speeds, turns, radii = grid["speeds_mps"], grid["turns_deg"], grid["radii_m"]
    sides, seeds, strategies = grid["sides"], grid["seeds"], grid["strategies"]
    if not (speeds and turns and radii and sides and seeds and strategies):
        raise ValueError(f"plot_study_maps needs every axis of the grid, got {dict(grid)}")
    outcome = {(r["strategy"], float(r["peak_speed"]), float(r["turn_deg"]),
                float(r["radius_m"]), r["side"], int(r["seed"])): _outcome(r) for r in records}
    fig = Figure(figsize=(max(9.0, 1.0 + 0.75 * len(turns) * len(strategies)),
                          max(4.0, 1.8 + 0.65 * len(radii) * len(speeds))),
                 layout="constrained")
    axes = fig.subplots(len(speeds), len(strategies), squeeze=False, sharex=True, sharey=True)
    gap = 0.06  # between cells, in cell widths
    tile_w, tile_h = (1.0 - gap) / len(sides), (1.0 - gap) / len(seeds)
    shown = {"success", *FAILURE_CAUSES}  # the legend: these always, others if drawn
    for row, speed in enumerate(speeds):
        for col, strategy in enumerate(strategies):
            ax = axes[row][col]
            for i, turn in enumerate(turns):
                for j, radius in enumerate(radii):
                    for a, side in enumerate(sides):
                        for b, seed in enumerate(seeds):
                            key = (strategy, float(speed), float(turn), float(radius), side,
                                   int(seed))
                            shown.add(outcome.get(key, "not run"))
                            ax.add_patch(Rectangle(
                                (i - 0.5 + gap / 2 + a * tile_w,
                                 j + 0.5 - gap / 2 - (b + 1) * tile_h), tile_w, tile_h,
                                facecolor=STUDY_COLOURS[outcome.get(key, "not run")],
                                edgecolor="white", linewidth=0.5))
            ax.set(xlim=(-0.5, len(turns) - 0.5), ylim=(-0.5, len(radii) - 0.5),
                   xticks=range(len(turns)), yticks=range(len(radii)),
                   xticklabels=[f"{x:g}" for x in turns],
                   yticklabels=[f"{x:g}" for x in radii],
                   title=f"{display_name(strategy)}, {speed:g} m/s")
            ax.tick_params(length=0)
            if row == len(speeds) - 1:
                ax.set_xlabel(r"arc angle $\varphi$ [deg]")
            if col == 0:
                ax.set_ylabel("arc radius r [m]")
    handles = [Patch(facecolor=c, label=name.replace("_", " "))
               for name, c in STUDY_COLOURS.items() if name in shown]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize="small")
    tiles = (f"tiles per cell: {' | '.join(sides)} across, seed{'s' if len(seeds) > 1 else ''} "
             f"{', '.join(str(s) for s in seeds)} down")
    fig.suptitle(f"{title}\n{tiles}" if title else tiles)
    return _save(fig, path)
