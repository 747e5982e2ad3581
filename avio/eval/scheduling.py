"""Where the benchmark suite's trials run: each in a fresh process, here or as Ray tasks.

A fresh process per task keeps speed and peak memory (``ru_maxrss``) per run, and a crash ends
one task, not the suite. Only the standard library is imported here (``ray`` lazily, an optional
extra), so a child process starts fast.
"""

from __future__ import annotations

import multiprocessing
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Protocol

from avio.errors import ConfigError

Outcome = tuple[object, str | None]  # (value, None) or (None, error text)


def call_safely(fn: Callable[[object], object], arg: object) -> dict:
    """``fn(arg)`` as ``{"value": ...}`` or ``{"error": "Type: message", "traceback": ...}``:
    exceptions travel back as text (avio's errors do not survive pickling)."""
    try:
        return {"value": fn(arg)}
    except Exception as exc:  # noqa: BLE001 - one failed run must not end the suite
        return {"error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=8)}


def _unwrap(reply: dict) -> Outcome:
    return (reply["value"], None) if "error" not in reply else (None, reply["error"])


def _in_fresh_process(fn: Callable[[object], object], arg: object) -> Outcome:
    """Run ``call_safely(fn, arg)`` in a new spawned process (its own memory and imports)."""
    ctx = multiprocessing.get_context("spawn")
    try:
        with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
            return _unwrap(pool.submit(call_safely, fn, arg).result())
    except BrokenProcessPool:
        return None, "the run's process died (crashed or was killed)"


class Scheduler(Protocol):
    """Runs ``fn`` over tasks, each in its own process; yields (index, outcome) as they end."""

    def run(self, fn: Callable[[object], object], tasks: list) -> Iterator[tuple[int, Outcome]]:
        ...


@dataclass
class LocalScheduler:
    """Each task in a fresh spawned process on this machine, ``workers`` at a time."""

    workers: int = 1

    def run(self, fn: Callable[[object], object], tasks: list) -> Iterator[tuple[int, Outcome]]:
        with ThreadPoolExecutor(max_workers=max(1, self.workers)) as pool:
            futures = {pool.submit(_in_fresh_process, fn, t): i for i, t in enumerate(tasks)}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()


def import_ray():  # noqa: ANN201 - the ray module (optional)
    """The ``ray`` module, or a ConfigError saying how to install it."""
    try:
        # Imported here: ray is an optional extra (``pip install avio[ray]``).
        import ray
    except ImportError:
        raise ConfigError("--ray needs `pip install avio[ray]` (ray is not installed)") from None
    return ray


class RayScheduler:
    """Each task as a Ray task in a fresh worker process (``max_calls=1``): ``ray.init()`` on
    this machine, or an existing cluster's ``address``."""

    def __init__(self, address: str | None = None) -> None:
        self.ray = import_ray()
        self.ray.init(address=address, ignore_reinit_error=True, log_to_driver=True)
        self.remote = self.ray.remote(max_calls=1)(call_safely)

    def run(self, fn: Callable[[object], object], tasks: list) -> Iterator[tuple[int, Outcome]]:
        refs = {self.remote.remote(fn, t): i for i, t in enumerate(tasks)}
        pending = list(refs)
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    yield refs[ref], _unwrap(self.ray.get(ref))
                except Exception as exc:  # noqa: BLE001 - a dead worker fails its row only
                    yield refs[ref], (None, f"{type(exc).__name__}: {exc}")
