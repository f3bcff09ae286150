"""Map per-item work over items in-process or over a local process pool, one failure never stopping
the others.

The interface is one function, `run_items(fn, items, ...)`: `fn(item) -> value` must be a picklable
top-level function with no engine import. A Ray backend slots in behind `engine="ray"` later without
touching stage code.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from tqdm import tqdm

from .errors import ConfigError, SocnavError

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class ItemResult(Generic[R]):
    """Outcome of one item: `value` when ok, else a reason `code` and `message`."""

    item_id: str
    ok: bool
    value: R | None = None
    code: str = ""
    message: str = ""


def _call(fn: Callable[[T], R], item_id: str, item: T) -> ItemResult[R]:
    try:
        return ItemResult(item_id, True, fn(item))
    except SocnavError as exc:
        return ItemResult(item_id, False, code=exc.code, message=str(exc))
    except Exception as exc:  # an unexpected failure of one item is recorded, not fatal to the run
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return ItemResult(item_id, False, code="unexpected_error", message=f"{item_id}: {tb}")


def run_items(
    fn: Callable[[T], R],
    items: Sequence[tuple[str, T]],
    *,
    workers: int = 1,
    engine: str = "local",
    desc: str = "items",
    progress: bool = True,
) -> Iterator[ItemResult[R]]:
    """Apply `fn` to each (item_id, item); yield results in the order of `items`.

    Args:
        fn: per-item function; exceptions are caught and returned as failed results.
        items: (item_id, item) pairs; ids name the item in the manifest's skip list.
        workers: 1 runs in-process; more uses a spawn-started process pool of that size.
        engine: "local" (only one so far; "ray" is reserved for the cluster backend).
        desc, progress: progress bar label and switch (bars go to stderr, off when not a TTY).
    """
    if engine != "local":
        raise ConfigError(None, "engine", f"unknown engine '{engine}'", "use --engine local")
    bar = tqdm(total=len(items), desc=desc, unit="item", disable=None if progress else True, leave=False)
    try:
        if workers <= 1 or len(items) <= 1:
            for item_id, item in items:
                res = _call(fn, item_id, item)
                bar.update(1)
                yield res
            return
        # spawn, not fork: the parent may hold pyarrow/torch thread pools that fork would corrupt.
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            done: dict[int, ItemResult[R]] = {}
            pending: dict[Future[Any], int] = {}
            next_submit, next_yield = 0, 0
            # Bounded in-flight window keeps memory flat and still yields in input order.
            window = workers * 2
            while next_yield < len(items):
                while next_submit < len(items) and len(pending) < window:
                    item_id, item = items[next_submit]
                    pending[pool.submit(_call, fn, item_id, item)] = next_submit
                    next_submit += 1
                finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                for fut in finished:
                    idx = pending.pop(fut)
                    try:
                        done[idx] = fut.result()
                    except Exception as exc:  # the worker process itself died
                        done[idx] = ItemResult(items[idx][0], False, code="worker_died", message=str(exc))
                    bar.update(1)
                while next_yield in done:
                    yield done.pop(next_yield)
                    next_yield += 1
    finally:
        bar.close()
