"""Worker processes that fail fast: a pool whose workers die as they start raises one clear error.

Under the ``spawn`` and ``forkserver`` start methods every worker process
imports the main script again (as ``__mp_main__``). A script that calls a
function starting workers at its top level, without ``if __name__ ==
"__main__":``, makes each worker call that function again while it is still
starting; Python refuses (a ``RuntimeError`` in the worker), the worker dies,
and ``multiprocessing.Pool`` starts another one, for ever.

:func:`map_in_processes` runs the jobs on a
:class:`concurrent.futures.ProcessPoolExecutor` instead, which notices a dead
worker, and turns that into one ``RuntimeError`` line naming the function, the
start method and the likely cause. A worker that finds itself called while it
is still starting (:func:`starting_worker`) exits at once and quietly, so the
error is not buried under one traceback per worker.
"""
from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any


def starting_worker() -> bool:
    """True while this process is a spawn/forkserver worker that is still importing the main script."""
    return bool(getattr(mp.current_process(), "_inheriting", False))


def exit_if_starting_worker() -> None:
    """In a worker that is still starting, end it quietly: its parent reports why (see the module
    docstring). Elsewhere nothing."""
    if starting_worker():
        raise SystemExit(1)


def guard_message(what: str, method: str) -> str:
    return (f"{what}: the worker processes died as they started (start method {method!r}): each worker "
            "imports the main script again, and a script that calls this at its top level starts workers "
            "from every worker; put the call under `if __name__ == \"__main__\":`")


def map_in_processes(fn: Callable[[Any], Any], jobs: Iterable[Any], workers: int, what: str,
                     method: str = "spawn") -> Iterator[Any]:
    """``fn(job)`` for every job in ``workers`` processes (start ``method``), results in job order.

    A worker that dies (at start: the missing main guard; later: killed, out of memory) raises
    ``RuntimeError`` with one line naming ``what`` instead of being restarted.
    """
    exit_if_starting_worker()
    done = 0
    try:
        with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context(method)) as pool:
            for result in pool.map(fn, jobs):
                done += 1
                yield result
    except BrokenProcessPool:
        if done == 0:
            raise RuntimeError(guard_message(what, method)) from None
        raise RuntimeError(f"{what}: a worker process died after {done} job(s) (killed, or out of "
                           "memory?)") from None


__all__ = ["exit_if_starting_worker", "guard_message", "map_in_processes", "starting_worker"]
