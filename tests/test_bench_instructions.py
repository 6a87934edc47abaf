"""``dt2c bench instructions`` counts exactly the chosen controller steps."""

import json
import shutil
from pathlib import Path

import pytest

from dt2c_drake.bench.instructions import collected, count
from dt2c_drake.cli import main as dt2c


def test_the_toggle_brackets_each_counted_step_and_nothing_else():
    """The toggle is called right before and right after each counted step, and only
    then: an even count, two per step (outside valgrind the real one does nothing)."""
    calls = []
    figures = count("hmc", 3, 4, collision=True, toggle=lambda: calls.append(1))
    assert len(calls) == 2 * 4
    assert figures["rows_active_steps"] == 0.0  # the loop starts 4.5 m from the board


def test_the_total_is_read_from_callgrinds_summary_line(tmp_path):
    out = tmp_path / "callgrind.out"
    out.write_text("version: 1\ncreator: callgrind-3.19.0\nevents: Ir\nsummary: 123456\n"
                   "totals: 123456\n")
    assert collected(out) == 123456
    (tmp_path / "other.txt").write_text("events: Ir\n")
    with pytest.raises(ValueError, match=r"other\.txt: no 'summary:' line"):
        collected(tmp_path / "other.txt")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None or shutil.which("cc") is None
                    or not Path("/usr/include/valgrind/callgrind.h").exists(),
                    reason="needs valgrind, its headers and a C compiler")
def test_a_count_under_callgrind_is_of_the_steps_alone(tmp_path):
    """Under callgrind: three controller steps without the dampers count between 10^5 and a
    few 10^6 instructions each; the whole program, startup included, would count about
    10^10."""
    out = tmp_path / "count.json"
    assert dt2c(["bench", "instructions", "--no-collision", "--first", "0", "--count", "3",
                 "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert 1e5 < figures["instructions_per_step"] < 5e6
    assert figures["count"] == 3 and figures["case"] == "without the dampers"
