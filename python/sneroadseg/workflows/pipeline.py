"""Frames in a pipeline: the next frames are prepared while the network runs on this one.

:class:`OrderedMap` maps a function over an iterator on worker threads and
yields the results in the iterator's order, at most ``prefetch`` items ahead
of the consumer (so memory stays flat on a long video). :class:`OrderedSink`
runs the work after the network (writing files, counting scores) on one
background thread, in the order it was given, at most ``depth`` calls
behind. Threads work here because the costly parts release the GIL: the C++
kernels of ``sneroadseg._core``, OpenCV's codecs, torch's and
onnxruntime's operators.

``prefetch=0`` (or ``depth=0``) runs everything in the calling thread, one
item at a time: the same calls in the same order, so the same results.

An exception in the function (or in the iterator) is raised by the
consumer when it reaches that item, with a note naming the item (``frame
um_000007``); the items after it are dropped, the threads stopped and
joined. Leaving the ``with`` block early (``break``, an exception,
``KeyboardInterrupt``) does the same.

>>> with OrderedMap(lambda x: x * x, range(5), prefetch=2) as squares:
...     list(squares)
[0, 1, 4, 9, 16]
"""
from __future__ import annotations

import collections
import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: What ``predict`` prepares ahead of the network by default: two frames, on one worker thread.
DEFAULT_PREFETCH = 2
DEFAULT_WORKERS = 1

_DONE = object()


def _noted(exc: BaseException, name: str | None) -> BaseException:
    """``exc`` with a note naming the item it came from (once)."""
    if name is not None and isinstance(exc, Exception):
        note = f"(while processing frame {name})"
        if note not in getattr(exc, "__notes__", ()):
            exc.add_note(note)
    return exc


def _check_counts(prefetch: int, workers: int) -> None:
    for what, v in (("prefetch", prefetch), ("workers", workers)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{what} must be a whole number >= 0, got {v!r}")
    if prefetch > 0 and workers < 1:
        raise ValueError(f"workers must be >= 1 when prefetch is {prefetch}, got {workers}")


class OrderedMap(Generic[T, R]):
    """``fn(item)`` for each item of ``items``, in order, computed up to ``prefetch`` items ahead.

    A feeder thread pulls the items (so a video is decoded off the calling
    thread too) and hands them to ``workers`` threads; at most ``prefetch``
    items are taken from the iterator and not yet consumed. ``name_of(item)``
    names an item in error notes (default: ``str(item)``). Use it as a
    context manager, so that an early exit stops the threads.
    """

    def __init__(self, fn: Callable[[T], R], items: Iterable[T], *, prefetch: int = DEFAULT_PREFETCH,
                 workers: int = DEFAULT_WORKERS, name_of: Callable[[T], str] | None = None) -> None:
        _check_counts(prefetch, workers)
        self.fn, self.items, self.prefetch, self.workers = fn, items, prefetch, workers
        self.name_of = name_of or str
        self._stop = threading.Event()
        self._slots = threading.Semaphore(prefetch) if prefetch else None
        self._queue: queue.Queue = queue.Queue()
        self._pool: ThreadPoolExecutor | None = None
        self._feeder: threading.Thread | None = None
        self._started = False

    # -- the calling thread

    def __enter__(self) -> OrderedMap[T, R]:
        self.start()
        return self

    def start(self) -> None:
        """Start preparing the first items now (``with`` does it; iterating does it otherwise)."""
        if self.prefetch and self._feeder is None and not self._stop.is_set():
            self._pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="sneroadseg-prep")
            self._feeder = threading.Thread(target=self._feed, name="sneroadseg-feed", daemon=True)
            self._feeder.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __iter__(self) -> Iterator[R]:
        if self._started:
            raise RuntimeError("an OrderedMap is iterated once")
        self._started = True
        if self.prefetch == 0:
            return self._serial()
        return self._pipelined()

    def _serial(self) -> Iterator[R]:
        for item in self.items:
            try:
                result = self.fn(item)
            except Exception as exc:
                raise _noted(exc, self.name_of(item)) from None
            yield result

    def _pipelined(self) -> Iterator[R]:
        self.start()
        try:
            while True:
                entry = self._queue.get()
                if entry is _DONE:
                    return
                name, fut, err = entry
                if err is not None:  # the iterator itself failed
                    raise err
                try:
                    result = fut.result()
                except Exception as exc:
                    raise _noted(exc, name) from None
                finally:
                    assert self._slots is not None
                    self._slots.release()
                yield result
        finally:
            self.close()

    def close(self) -> None:
        """Stop the feeder, drop what is queued, join the threads (idempotent)."""
        self._stop.set()
        if self._slots is not None:
            self._slots.release()  # a feeder waiting for a slot sees the stop
        feeder, self._feeder = self._feeder, None
        if feeder is not None:
            while feeder.is_alive():
                self._drain()
                feeder.join(timeout=0.05)
        self._drain()
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        if hasattr(self.items, "close") and (self._started or self.prefetch):
            try:
                self.items.close()  # a generator: its finally blocks run (a video is released)
            except Exception:  # a generator that is still running elsewhere, or fails on close
                pass

    def _drain(self) -> None:
        while True:
            try:
                entry = self._queue.get_nowait()
            except queue.Empty:
                return
            if entry is not _DONE and entry[1] is not None:
                entry[1].cancel()

    # -- the feeder thread

    def _feed(self) -> None:
        assert self._slots is not None and self._pool is not None
        it = iter(self.items)
        try:
            while True:
                self._slots.acquire()
                if self._stop.is_set():
                    return
                try:
                    item = next(it)
                except StopIteration:
                    return
                self._queue.put((self.name_of(item), self._pool.submit(self.fn, item), None))
        except BaseException as exc:  # the iterator failed: the consumer raises it in its turn
            self._queue.put((None, None, exc))
        finally:
            self._queue.put(_DONE)


class OrderedSink:
    """Calls run on one background thread in the order given, at most ``depth`` behind the caller.

    :meth:`submit` waits while ``depth`` calls are pending; an exception of
    a call is raised by the next :meth:`submit` or by :meth:`close` (with a
    note naming the call's ``name``), and the calls after it are dropped.
    ``depth=0`` runs each call at once in the calling thread.
    """

    def __init__(self, depth: int = DEFAULT_PREFETCH) -> None:
        _check_counts(depth, 1)
        self.depth = depth
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sneroadseg-write") if depth else None
        self._pending: collections.deque[tuple[str | None, Future]] = collections.deque()
        self._failed = False

    def __enter__(self) -> OrderedSink:
        return self

    def __exit__(self, exc_type, *rest: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def submit(self, fn: Callable[..., Any], *args: Any, name: str | None = None) -> None:
        if self._pool is None:
            try:
                fn(*args)
            except Exception as exc:
                raise _noted(exc, name) from None
            return
        while self._pending and (len(self._pending) >= self.depth or self._pending[0][1].done()):
            self._wait_oldest()
        self._pending.append((name, self._pool.submit(self._run, fn, args)))

    def _run(self, fn: Callable[..., Any], args: tuple) -> None:  # on the sink's thread, in order
        if self._failed:
            return  # a call before failed: the calls after it are dropped, not run
        try:
            fn(*args)
        except BaseException:
            self._failed = True
            raise

    def _wait_oldest(self) -> None:
        name, fut = self._pending.popleft()
        try:
            fut.result()
        except Exception as exc:
            self.abort()
            raise _noted(exc, name) from None

    def close(self) -> None:
        """Wait for every pending call; raise the first one's exception."""
        while self._pending:
            self._wait_oldest()
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    def abort(self) -> None:
        """Drop the calls not started, wait for the running one."""
        for _, fut in self._pending:
            fut.cancel()
        self._pending.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
