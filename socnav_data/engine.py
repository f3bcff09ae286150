"""Map per-item work over items in-process, over a local process pool or on a Ray cluster, one
failure never stopping the others.

The interface is one function, `run_items(fn, items, ...)`: `fn(item) -> value` must be a picklable
top-level function with no engine import. The engine is chosen per call (`engine=`) or for the process
(`use_engine`, which the CLI's `--engine` / `--ray-address` call; else `SOCNAV_ENGINE` and `RAY_ADDRESS`),
so stage code never names one. `engine="ray"` runs each item as a Ray task (`socnav_data.ray_engine`).
"""

from __future__ import annotations

import gc
import logging
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import resource_tracker
from multiprocessing import util as mp_util
from multiprocessing.synchronize import SemLock
from typing import Any, Generic, TypeVar

from tqdm import tqdm

from .errors import ConfigError, SocnavError

T = TypeVar("T")
R = TypeVar("R")
log = logging.getLogger(__name__)
ENGINES = ("local", "ray")
TRANSIENT_CODES = ("worker_died",)  # may pass on a retry (Ray reruns them; the CLI suggests a rerun)
_chosen: dict[str, str | None] = {}


def use_engine(engine: str | None = None, address: str | None = None) -> None:
    """Pick the engine (and Ray address) for every later `run_items` of this process; None: from the
    environment (`SOCNAV_ENGINE`, `RAY_ADDRESS`), else local."""
    if engine is not None and engine not in ENGINES:
        raise ConfigError(None, "engine", f"unknown engine '{engine}'", f"use one of {', '.join(ENGINES)}")
    _chosen.clear()
    if engine is not None:
        _chosen["engine"] = engine
    if address:
        _chosen["address"] = address


def current_engine() -> tuple[str, str | None]:
    """(engine, Ray address or None) in force: `use_engine`'s, else the environment's, else local."""
    engine = _chosen.get("engine") or os.environ.get("SOCNAV_ENGINE") or "local"
    if engine not in ENGINES:
        raise ConfigError(None, "SOCNAV_ENGINE", f"unknown engine '{engine}'", f"use one of {', '.join(ENGINES)}")
    return engine, _chosen.get("address") or os.environ.get("RAY_ADDRESS") or None
# Codes of failures outside the typed errors: bugs (or the machine), logged with their traceback.
BUG_CODES = ("unexpected_error", "transport_error")


@dataclass(frozen=True)
class ItemResult(Generic[R]):
    """Outcome of one item: `value` when ok, else a reason `code` and `message`."""

    item_id: str
    ok: bool
    value: R | None = None
    code: str = ""
    message: str = ""
    error: SocnavError | None = None  # the typed error itself (path, field, hint), when the item raised one
    traceback: str = ""  # the formatted traceback of an `unexpected_error` (a bug): for logs, not manifests


def _call(fn: Callable[[T], R], item_id: str, item: T) -> ItemResult[R]:
    try:
        return ItemResult(item_id, True, fn(item))
    except SocnavError as exc:
        return ItemResult(item_id, False, code=exc.code, message=str(exc), error=exc)
    except Exception as exc:  # an unexpected failure of one item is recorded, not fatal to the run
        line = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return ItemResult(item_id, False, code="unexpected_error", message=f"{item_id}: {line}",
                          traceback=traceback.format_exc())


def _logged(res: ItemResult[R]) -> ItemResult[R]:
    """Log a bug's traceback at ERROR (the one-line message stays in the result and the manifest)."""
    if res.code in BUG_CODES:
        log.error("%s [%s: a bug, not a problem of the input]\n%s",
                  res.message, res.code, res.traceback.rstrip() or "(no traceback)")
    return res


def run_items(
    fn: Callable[[T], R],
    items: Sequence[tuple[str, T]],
    *,
    workers: int = 1,
    engine: str | None = None,
    desc: str = "items",
    progress: bool = True,
    cpus: float = 1.0,
    memory_mb: float | None = None,
) -> Iterator[ItemResult[R]]:
    """Apply `fn` to each (item_id, item); yield results in the order of `items`.

    Args:
        fn: per-item function; exceptions are caught and returned as failed results.
        items: (item_id, item) pairs; ids name the item in the manifest's skip list.
        workers: local: 1 runs in-process, more a spawn-started process pool of that size; Ray: the CPUs
            of an embedded cluster (a joined cluster has its own).
        engine: "local" or "ray"; None: `current_engine()`.
        desc, progress: progress bar label and switch (bars go to stderr, off when not a TTY).
        cpus, memory_mb: what one item needs (Ray schedules by them; the local pool ignores them).
    """
    engine, address = (engine, current_engine()[1]) if engine is not None else current_engine()
    if engine not in ENGINES:
        raise ConfigError(None, "engine", f"unknown engine '{engine}'", f"use one of {', '.join(ENGINES)}")
    bar = tqdm(total=len(items), desc=desc, unit="item", disable=None if progress else True, leave=False)
    try:
        if engine == "ray" and items:
            from .ray_engine import run_on_ray

            for res in run_on_ray(fn, items, workers=workers, address=address, cpus=cpus, memory_mb=memory_mb,
                                  transient=TRANSIENT_CODES, bar=bar):
                yield _logged(res)
            return
        if workers <= 1 or len(items) <= 1:
            for item_id, item in items:
                res = _call(fn, item_id, item)
                bar.update(1)
                yield _logged(res)
            return
        tracker_was_running = _tracker_running()
        results = _run_pool(fn, items, workers, bar)
        try:
            for res in results:
                yield _logged(res)
        finally:
            results.close()  # shuts the pools down, also when the caller stops early
            del results
            if not tracker_was_running:
                _stop_tracker()
    finally:
        bar.close()


def _tracker_running() -> bool:
    """Whether this process already holds multiprocessing's resource tracker (started here or inherited)."""
    return getattr(resource_tracker._resource_tracker, "_fd", None) is not None


def _stop_tracker() -> None:
    """Stop and reap the resource tracker that our pools started, once their semaphores are gone.

    The tracker is a child process that outlives its parent by design ("no need to wait on pid"): left
    running it is orphaned when the CLI exits, and under a parent that does not reap orphans (a
    container's shell as PID 1, a CI runner, a subreaper) it stays behind as a `<defunct>` process. Our
    pools are shut down here, so their queues' semaphores are collected first; if any is still alive
    (held elsewhere), or another child process is alive, the tracker is left alone: unregistering into a
    stopped tracker relaunches it, and the tracker only ends once every process holding its pipe has.
    """
    gc.collect()
    registry = getattr(mp_util, "_finalizer_registry", None)
    if registry is None or any(getattr(f, "_callback", None) is SemLock._cleanup for f in list(registry.values())):
        return
    if mp.active_children():  # another process holds the tracker's pipe: stopping would wait for it
        return
    stop = getattr(resource_tracker._resource_tracker, "_stop", None)
    if stop is not None:
        try:
            stop()
        except (OSError, ChildProcessError):  # already gone: nothing left to reap
            pass


def _new_pool(workers: int) -> ProcessPoolExecutor:
    # spawn, not fork: the parent may hold pyarrow/torch thread pools that fork would corrupt.
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))


def _transport_failure(item_id: str, exc: BaseException) -> ItemResult[Any]:
    """A failure outside the item's own code: its worker died, or its argument or result could not
    be sent between processes (pickling)."""
    if isinstance(exc, BrokenProcessPool):
        return ItemResult(item_id, False, code="worker_died",
                          message=f"{item_id}: the worker process died (crash or out of memory): {exc}")
    return ItemResult(item_id, False, code="transport_error",
                      message=f"{item_id}: {type(exc).__name__} sending the item or its result between processes: {exc}",
                      traceback="".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))


def _run_alone(fn: Callable[[T], R], item_id: str, item: T) -> ItemResult[R]:
    """Run one item in a pool of its own: the way to tell which item kills its worker process."""
    with _new_pool(1) as pool:
        try:
            return pool.submit(_call, fn, item_id, item).result()
        except Exception as exc:
            return _transport_failure(item_id, exc)


def _rerun_alone(fn: Callable[[T], R], items: list[tuple[int, tuple[str, T]]], workers: int) -> dict[int, ItemResult[R]]:
    """Rerun items each in its own one-process pool, `workers` of them at a time."""
    with ThreadPoolExecutor(max_workers=workers) as threads:
        futures = {idx: threads.submit(_run_alone, fn, *item) for idx, item in items}
        return {idx: fut.result() for idx, fut in futures.items()}


def _run_pool(fn: Callable[[T], R], items: Sequence[tuple[str, T]], workers: int, bar: tqdm) -> Iterator[ItemResult[R]]:
    """The process-pool path of `run_items`, in input order, surviving worker crashes.

    A worker that dies (segfault in native code, OOM kill) breaks the whole pool and fails every item
    in flight. Those items are then rerun each in a pool of its own (`workers` at a time), so only the
    item that crashes again is recorded as `worker_died`; a fresh pool takes the rest. An item whose
    argument or result cannot be pickled is recorded as `transport_error`.
    """
    done: dict[int, ItemResult[R]] = {}
    pending: dict[Future[Any], int] = {}
    next_submit, next_yield = 0, 0
    window = workers * 2  # bounded in-flight window: memory stays flat, results still come in order
    pool = _new_pool(workers)
    try:
        while next_yield < len(items):
            broken = False
            while next_submit < len(items) and len(pending) < window and not broken:
                item_id, item = items[next_submit]
                try:
                    pending[pool.submit(_call, fn, item_id, item)] = next_submit
                except BrokenProcessPool:
                    broken = True
                    continue
                next_submit += 1
            if pending and not broken:
                finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                for fut in finished:
                    try:
                        done[pending[fut]] = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        continue
                    except Exception as exc:  # e.g. an unpicklable result: this item only
                        done[pending[fut]] = _transport_failure(items[pending[fut]][0], exc)
                    pending.pop(fut)
                    bar.update(1)
            if broken:
                pool.shutdown(wait=True, cancel_futures=True)
                suspects = [(idx, items[idx]) for idx in sorted(pending.values())]
                done.update(_rerun_alone(fn, suspects, workers))
                bar.update(len(suspects))
                pending.clear()
                pool = _new_pool(workers)
            while next_yield in done:
                yield done.pop(next_yield)
                next_yield += 1
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
