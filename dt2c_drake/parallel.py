"""Running many independent simulations in worker processes (``dt2c benchmark``, ``dt2c sweep``,
``dt2c study``, ``dt2c stress`` and ``dt2c recovery`` run their runs with it), on this machine
or on a Ray cluster (``--backend ray``, ``--address``; docs/cluster.md), and keeping each
run's record as it arrives (a rerun skips the runs done)."""

import argparse
import concurrent.futures
import contextlib
import dataclasses
import json
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from tqdm import tqdm

R = TypeVar("R")
BACKENDS = ("local", "ray")
RAY_INSTALL = 'pip install -e ".[cluster]"'


@dataclasses.dataclass(frozen=True)
class Backend:
    """Where the runs run: ``local`` worker processes, or ``ray`` tasks on the cluster at
    ``address`` (None: a local Ray instance started for the command, of ``jobs`` CPUs)."""

    name: str = "local"
    address: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "Backend":
        if args.address is not None and args.backend != "ray":
            raise ValueError(f"--address {args.address}: needs --backend ray")
        return cls(args.backend, args.address)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend local|ray`` and ``--address`` (see :class:`Backend`)."""
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="local worker processes (default) or a Ray cluster "
                             f"(needs the cluster extra: {RAY_INSTALL})")
    parser.add_argument("--address", help="the Ray cluster's address, e.g. 10.0.0.1:6379 "
                                          "(default: start a local Ray instance)")


CrashHandler = Callable[[tuple[Any, ...], str], str | None]


def run_in_processes(function: Callable[..., R], task_args: Iterable[tuple[Any, ...]], jobs: int,
                     on_result: Callable[[R], str | None], desc: str,
                     interrupt_message: str, backend: Backend | None = None,
                     on_crash: CrashHandler | None = None) -> bool:
    """Call ``function(*args)`` for every ``args`` of ``task_args`` in ``jobs`` worker
    processes and hand each result to ``on_result`` in the main process as it arrives (in
    completion order), under a progress bar on stderr; a string ``on_result`` returns becomes
    the bar's postfix. Returns whether every task finished: on Ctrl-C it prints
    ``interrupt_message`` to stderr, cancels the tasks not yet started and returns False,
    keeping what ``on_result`` already got. An exception raised in a task propagates.

    The workers are started with "spawn", not "fork": a forked worker would inherit the
    parent's Drake/VTK state (threads, GL contexts, open handles), which is not fork-safe. So
    ``function`` and its arguments must be picklable, ``function`` at module level.

    With ``backend`` ray (:func:`run_on_ray`) the tasks are Ray tasks, and a task whose worker
    died is tried once more, then handed to ``on_crash`` (args, error) and the others go on.
    """
    if backend is not None and backend.name == "ray":
        return run_on_ray(function, list(task_args), jobs, on_result, desc, interrupt_message,
                          backend.address, on_crash)
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=context) as pool:
        futures = [pool.submit(function, *args) for args in task_args]
        return _follow((on_result(f.result()) for f in concurrent.futures.as_completed(futures)),
                       len(futures), desc, interrupt_message,
                       lambda: [future.cancel() for future in futures])


def _follow(postfixes: Iterable[str | None], total: int, desc: str, interrupt_message: str,
            cancel: Callable[[], Any]) -> bool:
    """Drives ``postfixes`` (one per finished task) under a progress bar; on Ctrl-C prints
    ``interrupt_message``, calls ``cancel`` and returns False."""
    try:
        with tqdm(total=total, desc=desc, unit="run", file=sys.stderr) as bar:
            for postfix in postfixes:
                if postfix is not None:
                    bar.set_postfix_str(postfix)
                bar.update()
    except KeyboardInterrupt:
        print(interrupt_message, file=sys.stderr)
        cancel()
        return False
    return True


def import_ray() -> Any:
    """The ray module, or a ValueError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ValueError(f"--backend ray: Ray is not installed (install it with {RAY_INSTALL})"
                         ) from None
    return ray


def run_on_ray(function: Callable[..., R], task_args: list[tuple[Any, ...]], jobs: int,
               on_result: Callable[[R], str | None], desc: str, interrupt_message: str,
               address: str | None = None, on_crash: CrashHandler | None = None) -> bool:
    """:func:`run_in_processes` on Ray: on the cluster at ``address``, or on a local Ray
    instance of ``jobs`` CPUs started (and shut down) here; one CPU a task. A task whose
    worker process died (killed, out of memory) is retried once by Ray
    (``max_retries=1``); if it dies again, ``on_crash(args, error)`` records it (default: a
    line on stderr) and the campaign goes on. An exception the task itself raises propagates,
    as in local worker processes."""
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else jobs, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    remote = ray.remote(num_cpus=1, max_retries=1)(function)
    pending = {remote.remote(*args): args for args in task_args}

    def postfixes() -> Iterable[str | None]:
        while pending:
            [done], _ = ray.wait(list(pending), num_returns=1)
            args = pending.pop(done)
            try:
                yield on_result(ray.get(done))
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError) as exc:
                yield (on_crash or _report_crash)(args, f"{type(exc).__name__}: {exc}"
                                                  .splitlines()[0])
            except ray.exceptions.RayTaskError as exc:
                raise exc.as_instanceof_cause() from None

    try:
        return _follow(postfixes(), len(pending), desc, interrupt_message,
                       lambda: [ray.cancel(ref) for ref in pending])
    finally:
        if started:
            ray.shutdown()


def _report_crash(args: tuple[Any, ...], error: str) -> str:
    print(f"a run crashed twice and is left out ({error}); its arguments: {args}",
          file=sys.stderr)
    return "a run crashed"


class CrashLog:
    """An ``on_crash`` handler that also records each crash, ``{"task": [repr of each
    argument], "error": ...}``, in the JSON list ``path`` (a rerun tries the run again)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __call__(self, args: tuple[Any, ...], error: str) -> str:
        records = json.loads(self.path.read_text()) if self.path.exists() else []
        records.append({"task": [repr(a) for a in args], "error": error})
        write_json(self.path, records)
        return _report_crash(args, error)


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
