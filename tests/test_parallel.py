"""The worker-process pool of ``dt2c benchmark``, ``sweep`` and ``study``, on a stdlib function (it
pickles by name, so the spawned workers need not import this module)."""

import math

import pytest

from dt2c_drake.parallel import run_in_processes


def test_every_task_runs_and_its_result_reaches_the_callback():
    results: list[float] = []
    assert run_in_processes(math.sqrt, [(4.0,), (9.0,), (16.0,)], 2, results.append,
                            desc="test", interrupt_message="interrupted")
    assert sorted(results) == [2.0, 3.0, 4.0]


def test_an_exception_in_a_task_propagates():
    with pytest.raises(ValueError, match="math domain error"):
        run_in_processes(math.sqrt, [(-1.0,)], 1, lambda result: None, desc="test",
                         interrupt_message="interrupted")


def test_ctrl_c_says_so_and_returns_false_keeping_what_finished(capsys):
    results: list[float] = []

    def interrupt(result: float) -> None:
        results.append(result)
        raise KeyboardInterrupt  # as Ctrl-C would, while the main process handles a result

    assert not run_in_processes(math.sqrt, [(4.0,)] * 5, 1, interrupt, desc="test",
                                interrupt_message="interrupted: keeping the finished runs")
    assert results == [2.0]
    assert "interrupted: keeping the finished runs" in capsys.readouterr().err
