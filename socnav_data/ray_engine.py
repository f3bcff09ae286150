"""Ray adapter: the cluster backend of `engine.run_items`. Every `ray` call lives here.

    results = run_on_ray(fn, items, workers=2, address=None, cpus=1.0, memory_mb=None, bar=tqdm(...))

One Ray task per item (`_remote_call`, which runs the engine's own `_call`, so an item's error is a
result, never a task failure). Tasks ask for `cpus` CPUs (SfM asks 2) and `memory_mb` where a stage
knows it; `max_retries` reruns a task whose worker process died (crash, SIGKILL, out of memory), and
`retry_exceptions` reruns only `TransientItemError`, raised for the engine's transient codes. The
driver keeps at most a window of tasks in flight, gathers them with `ray.wait` into the caller's
progress bar and yields results in input order, so a Ray run writes the same manifest as a local one.
Items and results are small (paths, configs, counts); each task writes its outputs itself, through its
stage's atomic unit mechanism, to a path every node sees. Nothing large travels through the object store.

Without an address an embedded cluster is started in this process (`ray.init(num_cpus=workers,
include_dashboard=False)`) and shut down at exit; with one (`--ray-address`, `RAY_ADDRESS`), the driver
joins that cluster (`num_cpus` is then the cluster's, as Ray requires).
"""

from __future__ import annotations

import atexit
import logging
import math
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

from .errors import EngineError

TOKEN_FILE = Path.home() / ".ray" / "auth_token"
# Clusters of Ray >= 2.59 (`ray start`, and embedded ones) authenticate with the token in ~/.ray/auth_token
# (or RAY_AUTH_TOKEN), but a driver sends it only in token mode, which Ray reads when it is imported: set
# it first where there is a token (and only before Ray's first import: a mode set later would reach the
# cluster processes this driver starts but not the driver). A cluster without authentication ignores it.
if ("RAY_AUTH_MODE" not in os.environ and "ray" not in sys.modules
        and (os.environ.get("RAY_AUTH_TOKEN") or TOKEN_FILE.is_file())):
    os.environ["RAY_AUTH_MODE"] = "token"

try:
    import ray
    from ray import exceptions as ray_errors
except ImportError as exc:  # the optional `ray` extra
    raise EngineError(None, "engine", f"Ray is not installed ({exc})",
                      "pip install -e '.[ray]' (or make setup-ray), or use --engine local") from exc

T = TypeVar("T")
log = logging.getLogger(__name__)
MAX_RETRIES = 3  # reruns of a task whose worker process died
CONNECT_TIMEOUT_S = 5.0
_started_here = False


class TransientItemError(Exception):
    """An item failed for a reason that may pass on a retry (an engine transient code): Ray reruns it."""

    def __init__(self, result: Any) -> None:
        super().__init__(result.message)
        self.result = result


def _remote_call(fn: Callable[[T], Any], item_id: str, item: T, transient: tuple[str, ...]) -> Any:
    from .engine import _call  # in the worker: the engine's own per-item wrapper (typed errors -> results)

    res = _call(fn, item_id, item)
    if not res.ok and res.code in transient:
        raise TransientItemError(res)
    return res


def _reachable(address: str) -> None:
    """Refuse an address whose head does not answer, naming it and what to check (fast, before Ray's
    own connection attempt, which waits much longer)."""
    if address == "auto" or address.startswith("ray://"):
        return
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=CONNECT_TIMEOUT_S):
            return
    except (OSError, ValueError) as exc:
        raise EngineError(None, "ray_address", f"cannot reach the Ray head at {address} ({exc})",
                          "check that `ray start --head` runs there (`ray status` on the head), that the address is "
                          "the one it printed (host:6379 by default) and that the port is open from this machine; "
                          "or drop --ray-address / RAY_ADDRESS for an embedded local cluster") from exc


def connect(address: str | None, workers: int) -> dict[str, float]:
    """Join the cluster at `address`, or start an embedded one of `workers` CPUs (once per process).

    Returns the cluster's resources (CPU count and so on)."""
    global _started_here
    if not ray.is_initialized():
        # Workers import the stage functions by module: give them this interpreter's import path.
        env = {"env_vars": {"PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}}
        try:
            if address:
                _reachable(address)
                ray.init(address=address, runtime_env=env, log_to_driver=False, configure_logging=False)
            else:
                ray.init(num_cpus=max(1, workers), include_dashboard=False, runtime_env=env, log_to_driver=False,
                         configure_logging=False)
                _started_here = True
                atexit.register(shutdown)
        except EngineError:
            raise
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"the Ray cluster at {address}" if address else "an embedded Ray cluster"
            raise EngineError(None, "ray_address", f"cannot connect to {where}: {exc}",
                              "check `ray status` on the head; a cluster with token authentication needs its token "
                              "here (RAY_AUTH_TOKEN, or ~/.ray/auth_token: `ray get-auth-token` on the head); or use "
                              "--engine local") from exc
    return dict(ray.cluster_resources())


def shutdown() -> None:
    """Stop the embedded cluster this process started (a joined cluster is left running)."""
    global _started_here
    if _started_here and ray.is_initialized():
        ray.shutdown()
    _started_here = False


def _failure(item_id: str, exc: BaseException) -> Any:
    """The result of a task Ray could not finish: its worker died each time, or a transport failure."""
    from .engine import ItemResult

    if isinstance(exc, TransientItemError):
        return exc.result
    if isinstance(exc, ray_errors.RayTaskError) and isinstance(exc.cause, TransientItemError):
        return exc.cause.result
    died = (ray_errors.WorkerCrashedError, ray_errors.NodeDiedError, ray_errors.OutOfMemoryError,
            ray_errors.LocalRayletDiedError)
    if isinstance(exc, died):
        return ItemResult(item_id, False, code="worker_died",
                          message=f"{item_id}: the Ray worker died {MAX_RETRIES + 1} times (crash or out of memory): "
                          f"{type(exc).__name__}")
    return ItemResult(item_id, False, code="transport_error",
                      message=f"{item_id}: {type(exc).__name__} running the item on Ray: {str(exc).splitlines()[0]}")


def run_on_ray(fn: Callable[[T], Any], items: Sequence[tuple[str, T]], *, workers: int, address: str | None,
               cpus: float, memory_mb: float | None, transient: tuple[str, ...], bar: Any) -> Iterator[Any]:
    """`engine.run_items` on Ray: one task per item; results (engine `ItemResult`s) in input order."""
    resources = connect(address, workers)
    total = resources.get("CPU", 1.0)
    need = min(cpus, total)  # an embedded cluster smaller than a task's ask still runs it, one at a time
    if need < cpus:
        log.warning("tasks ask %s CPUs, the cluster has %s: running them with %s", cpus, total, need)
    opts: dict[str, Any] = {"num_cpus": need, "max_retries": MAX_RETRIES, "retry_exceptions": [TransientItemError]}
    if memory_mb:
        opts["memory"] = int(memory_mb * 2**20)
    task = ray.remote(_remote_call).options(**opts)
    fn_ref = ray.put(fn)  # the function once, not once per task
    window = max(2, int(2 * math.ceil(total / need)))  # in flight: enough to keep every CPU busy
    pending: dict[Any, int] = {}
    done: dict[int, Any] = {}
    next_submit = next_yield = 0
    t0 = time.perf_counter()
    try:
        while next_yield < len(items):
            while next_submit < len(items) and len(pending) < window:
                item_id, item = items[next_submit]
                pending[task.remote(fn_ref, item_id, item, transient)] = next_submit
                next_submit += 1
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                idx = pending.pop(ref)
                try:
                    done[idx] = ray.get(ref)
                except Exception as exc:  # the task itself failed: its worker died each time, or transport
                    done[idx] = _failure(items[idx][0], exc)
                bar.update(1)
            while next_yield in done:
                yield done.pop(next_yield)
                next_yield += 1
    finally:
        for ref in pending:  # the caller stopped early (or an interrupt): nothing left running for it
            ray.cancel(ref, force=True)
    log.info("ray: %d items in %.1fs on %s CPUs", len(items), time.perf_counter() - t0, total)
