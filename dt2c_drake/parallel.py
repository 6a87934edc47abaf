"""Running many independent simulations in worker processes (``dt2c benchmark``, ``dt2c sweep``,
``dt2c study`` and ``dt2c stress`` run their runs with it), and keeping each run's record as
it arrives (a rerun skips the runs done)."""

import concurrent.futures
import contextlib
import json
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from tqdm import tqdm

R = TypeVar("R")


def run_in_processes(function: Callable[..., R], task_args: Iterable[tuple[Any, ...]], jobs: int,
                     on_result: Callable[[R], str | None], desc: str,
                     interrupt_message: str) -> bool:
    """Call ``function(*args)`` for every ``args`` of ``task_args`` in ``jobs`` worker
    processes and hand each result to ``on_result`` in the main process as it arrives (in
    completion order), under a progress bar on stderr; a string ``on_result`` returns becomes
    the bar's postfix. Returns whether every task finished: on Ctrl-C it prints
    ``interrupt_message`` to stderr, cancels the tasks not yet started and returns False,
    keeping what ``on_result`` already got. An exception raised in a task propagates.

    The workers are started with "spawn", not "fork": a forked worker would inherit the
    parent's Drake/VTK state (threads, GL contexts, open handles), which is not fork-safe. So
    ``function`` and its arguments must be picklable, ``function`` at module level.
    """
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=context) as pool:
        futures = [pool.submit(function, *args) for args in task_args]
        try:
            with tqdm(total=len(futures), desc=desc, unit="run", file=sys.stderr) as bar:
                for future in concurrent.futures.as_completed(futures):
                    postfix = on_result(future.result())
                    if postfix is not None:
                        bar.set_postfix_str(postfix)
                    bar.update()
        except KeyboardInterrupt:
            print(interrupt_message, file=sys.stderr)
            for future in futures:
                future.cancel()
            return False
    return True


def write_json(path: Path, data: Any) -> None:
    """Writes ``data`` to ``path`` whole or not at all (an interrupted write leaves ``path``
    as it is)."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(data, indent=1))
    os.replace(partial, path)


def load_records(folder: Path, keys: Sequence[str]) -> dict[str, dict]:
    """The records ``folder/<key>.json`` that exist and are whole, by key."""
    done = {}
    for key in keys:
        with contextlib.suppress(FileNotFoundError, json.JSONDecodeError):  # not run, or cut
            done[key] = json.loads((folder / f"{key}.json").read_text())
    return done
