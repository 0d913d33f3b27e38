"""A C loop over independent items, split over torch's intra-op threads.

torch runs its own vector operations on ``torch.get_num_threads()`` threads; a C loop called
through :mod:`ctypes` runs on one, and the world step's C loops (the LoS of every link, the
movers' moves) would leave the other cores idle. ctypes releases the GIL for the call, so
the loop's items are cut into contiguous parts, one per thread, the last run by the caller
and the others by a small pool of Python threads. Every item's answer depends on its own
inputs only, so the results are the same for any split; with one thread (training's
``torch_threads: 1``) or few items nothing is split.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import torch

T = TypeVar("T")

#: Fewest items per part: below this the pool's hand-off (~20-50 us) costs more than it saves.
MIN_ITEMS_PER_PART = 2048
#: The most parts a loop is cut into.
MAX_PARTS = 16

_LOCK = threading.Lock()
_POOL: dict[str, object] = {}


def _executor(workers: int) -> ThreadPoolExecutor:
    """The process's pool with at least ``workers`` threads (made again after a fork: a
    forked child inherits the pool object but not its threads)."""
    with _LOCK:
        pool = _POOL.get("pool")
        if pool is None or _POOL.get("pid") != os.getpid() or _POOL.get("size", 0) < workers:
            pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="aeronet-native")
            _POOL.update(pool=pool, pid=os.getpid(), size=workers)
        return pool  # type: ignore[return-value]


def parts(n: int) -> int:
    """How many parts a loop of ``n`` items is cut into here."""
    return max(1, min(torch.get_num_threads(), n // MIN_ITEMS_PER_PART, MAX_PARTS))


def split(n: int, run: Callable[[int, int], T], items_per_index: int = 1) -> list[T]:
    """``[run(lo, hi), ...]`` over contiguous parts of ``range(n)`` in order, run at once on
    :func:`parts` threads (the caller's among them), each index holding ``items_per_index``
    items (a whole environment's links, say). ``run`` must release the GIL for the parallel
    part (a ctypes call)."""
    p = min(parts(n * items_per_index), n)
    if p <= 1:
        return [run(0, n)]
    step = -(-n // p)
    bounds = [(lo, min(lo + step, n)) for lo in range(0, n, step)]
    pool = _executor(len(bounds) - 1)
    futures = [pool.submit(run, lo, hi) for lo, hi in bounds[:-1]]
    try:
        last = run(*bounds[-1])
    finally:
        done = [f.result() for f in futures]
    return [*done, last]
