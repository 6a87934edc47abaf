"""Table IV in Markdown and the PNG figures (Figs. 3 and 5, sweep), without a display."""

import json

import numpy as np
import pytest
from helpers import RUN_A, RUN_B, RUN_FAILED, TS, record, synthetic_log

from dt2c_drake.analysis.loss import FAILURE_CAUSES
from dt2c_drake.analysis.metrics import strategy_table
from dt2c_drake.analysis.report import (
    SETTLED_AT_START,
    STUDY_COLOURS,
    comparison_table,
    display_name,
    markdown_report,
    markdown_table,
    plot_run,
    plot_strategies,
    plot_study_maps,
    plot_sweep,
)
from dt2c_drake.cli import main as dt2c

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def table_iv_like() -> dict:
    return strategy_table({
        "apvs+dt2c": [record(TS, RUN_A), record(TS, RUN_B)],
        "apvs+hmc": [record(TS, RUN_FAILED, False)] * 2,
    })


def rows(markdown: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in markdown.splitlines()]


def test_display_name():
    assert display_name("apvs+dt2c") == "APVS + DT2C"
    assert display_name("avs+vdt2c") == "AVS + vDT2C"
    assert display_name("avs+hmc") == "AVS + HMC"


def test_markdown_table_has_table_iv_columns_and_dashes_without_successes():
    table = table_iv_like()
    lines = rows(markdown_table(table))
    header, _, good, failed = lines
    assert header[:4] == ["Strategy", "Success Rate",
                          "Mean RMSE (Euclidean Distance Error) [m]",
                          "RMSE SD (Euclidean Distance Error) [m]"]
    assert header[-1] == "RMSE SD (Yaw Error) [deg]"
    assert len(header) == 10
    assert good[:2] == ["APVS + DT2C", "2/2"]
    assert float(good[2]) == pytest.approx(table["apvs+dt2c"]["position_m"]["mean"], abs=5e-4)
    assert good[4:] == [SETTLED_AT_START, "-"] * 3  # zero angle errors: settled from t = 0
    assert failed == ["APVS + HMC", "0/2"] + ["-"] * 8
    whole = rows(markdown_table(table, "whole_run"))[2]
    assert whole[4:] == ["0.000"] * 6


def test_whole_run_table_and_report():
    table = table_iv_like()
    good = rows(markdown_table(table, "whole_run"))[2]
    assert float(good[2]) == pytest.approx(table["apvs+dt2c"]["position_m"]["whole_run_mean"],
                                           abs=5e-4)
    report = markdown_report(table)
    assert "Whole-run RMSE" in report
    assert "Settling time (Yaw Error) [s]" in report
    with pytest.raises(ValueError, match="kind"):
        markdown_table(table, "bogus")


def dynamic_log(seed: int) -> dict[str, np.ndarray]:
    t = np.linspace(0.0, 16.0, 801)
    rng = np.random.default_rng(seed)
    return synthetic_log(t, 4.75 * np.exp(-0.4 * t) + 0.01 * rng.random(t.size),
                         25.0 * np.exp(-0.3 * t) * np.cos(t))


def assert_png(path) -> None:
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC)
    assert len(data) > 10_000


def test_plot_run_writes_a_png(tmp_path):
    path = plot_run(dynamic_log(0), tmp_path / "figs" / "run.png", title="APVS + DT2C")
    assert path == tmp_path / "figs" / "run.png"
    assert_png(path)


def test_plot_strategies_writes_a_png(tmp_path):
    logs = {s: dynamic_log(i) for i, s in enumerate(("apvs+dt2c", "avs+dt2c", "apvs+hmc"))}
    assert_png(plot_strategies(logs, tmp_path / "strategies.png"))
    with pytest.raises(ValueError, match="at least one"):
        plot_strategies({}, tmp_path / "none.png")


def test_plot_run_names_a_missing_path():
    log = dynamic_log(0)
    del log["p_WV"]
    with pytest.raises(ValueError, match="p_WV"):
        plot_run(log, "unused.png")


def test_plot_sweep_writes_a_png(tmp_path):
    results = [
        {"strategy": s, "peak_speed": v, "success": ok}
        for s, limit in (("apvs+dt2c", 2.0), ("apvs+hmc", 0.5))
        for v in (0.5, 1.0, 1.5, 2.0, 2.5)
        for ok in (v <= limit, v < limit)
    ]
    assert_png(plot_sweep(results, tmp_path / "sweep.png"))
    with pytest.raises(ValueError, match="peak_speed"):
        plot_sweep([{"strategy": "s", "success": True}], tmp_path / "bad.png")


def test_plot_study_maps_writes_a_png_with_a_colour_per_cause(tmp_path):
    assert set(FAILURE_CAUSES) < set(STUDY_COLOURS)
    grid = {"speeds_mps": [1.0, 2.0], "turns_deg": [45.0, 90.0], "radii_m": [0.5, 1.0],
            "sides": ["left", "right"], "seeds": [1], "strategies": ["apvs+dt2c", "apvs+hmc"]}
    causes = [None, *FAILURE_CAUSES]
    records = [{"strategy": s, "peak_speed": v, "turn_deg": a, "radius_m": 1.0, "side": "left",
                "seed": 1, "success": cause is None, "failure_cause": cause}
               for s in grid["strategies"] for v in grid["speeds_mps"] for a in grid["turns_deg"]
               for cause in [causes[int(v + a) % len(causes)]]]
    assert_png(plot_study_maps(records, grid, tmp_path / "maps.png", title="a study"))
    with pytest.raises(ValueError, match="every axis"):
        plot_study_maps(records, {**grid, "seeds": []}, tmp_path / "bad.png")


def test_comparison_table_puts_benchmarks_side_by_side():
    table = table_iv_like()
    results = {"complete": True, "overrides": [], **table}
    lines = rows(comparison_table({"first": results, "second": results}))
    assert lines[0][:3] == ["Variant", "Strategy", "Success"]
    first = lines[2]
    assert first[:3] == ["first", "APVS + DT2C", "2/2"]
    assert float(first[3]) == pytest.approx(table["apvs+dt2c"]["position_m"]["mean"], abs=5e-4)
    assert first[4] == SETTLED_AT_START  # zero yaw error throughout
    assert lines[3][:4] == ["first", "APVS + HMC", "0/2", "-"]
    assert [row[0] for row in lines[2:]] == ["first", "first", "second", "second"]


def test_compare_prints_the_table_of_the_folders_results(tmp_path, capsys):
    results = {label: {"complete": True, "overrides": [], **table_iv_like()}
               for label in ("first", "second")}
    for label, content in results.items():
        (tmp_path / label).mkdir()
        (tmp_path / label / "results.json").write_text(json.dumps(content))
    out = tmp_path / "compare.md"
    assert dt2c(["compare", f"first={tmp_path / 'first'}", f"second={tmp_path / 'second'}",
                 "--out", str(out)]) == 0
    assert capsys.readouterr().out == out.read_text() == comparison_table(results)
    assert dt2c(["compare", f"x={tmp_path / 'missing'}"]) == 2
    assert "results.json: cannot read" in capsys.readouterr().err


def test_plot_visibility_writes_a_png_and_names_a_bad_input(tmp_path, capsys):
    t = np.linspace(0.0, 2.0, 101)
    log = synthetic_log(t, 2.0 * np.exp(-t), 10.0 * np.exp(-t))
    log["p_WT"] = log["p_WCstar"]
    log["R_WT"] = log["R_WCstar"]
    log["markers_used"] = np.full(t.size, 4.0)
    log["reference_scale"] = np.linspace(0.5, 1.0, t.size)
    np.savez(tmp_path / "run.npz", **log)
    assert dt2c(["plot", "visibility", f"a={tmp_path / 'run.npz'}",
                 "--out", str(tmp_path / "v.png")]) == 0
    assert_png(tmp_path / "v.png")
    assert dt2c(["plot", "visibility", f"a={tmp_path / 'none.npz'}"]) == 2
    assert "none.npz: cannot read a run's time series" in capsys.readouterr().err
