"""How many chunks a row-parallel C kernel call is cut into (``omp_rows.c``).

A C kernel whose rows are independent (each row's outputs depend on that row's inputs alone:
the LoS of a link, the exact solve of a cell, an RNG draw at a counter) gives the same bits
whether it runs over all rows at once or over contiguous chunks of them. Such a kernel takes a
``parts`` argument and runs its chunks side by side in one parallel region of the OpenMP
runtime torch runs on, so torch's own team of threads does the work (a second pool of
threads would compete with torch's, which spin between its parallel regions).

Why torch's thread count: it is the one knob a user already sets (``train.torch_threads``,
``torch.set_num_threads``); the main job's trainings set it to 1 each, so that two of them
share two cores, and with 1 nothing changes: the call runs whole, in the calling thread.

A chunk gets at least ``min_rows`` rows: a parallel region costs a few microseconds, and a
call too small to repay it runs whole.

A forked child runs every call whole: GNU libgomp's team does not survive a fork, and a
parallel region in the child waits forever for the parent's threads (torch's own parallel
operations hang there too, measured; :mod:`aeronet.experiments.executor` spawns its workers).
"""

from __future__ import annotations

import os

import torch

#: The most chunks a call is cut into; None: ``torch.get_num_threads()``. (Benchmarks set 1
#: to time the kernels whole, in one thread, beside the split; a forked child sets 1.)
THREADS: int | None = None


def _whole_after_fork() -> None:
    global THREADS
    THREADS = 1


os.register_at_fork(after_in_child=_whole_after_fork)


def parts(n_rows: int, min_rows: int, threads: int | None = None) -> int:
    """Into how many chunks a call over ``n_rows`` rows is cut: at most ``threads`` (default
    :data:`THREADS`, else ``torch.get_num_threads()``), each of at least ``min_rows`` rows;
    1 when there is nothing to share."""
    if threads is None:
        threads = torch.get_num_threads() if THREADS is None else THREADS
    return max(1, min(threads, n_rows // max(1, min_rows)))


def status() -> str:
    """How the row-parallel kernels run here: on how many chunks at most, in which team."""
    from aeronet.native import build

    if None in build.omp_functions():
        return "whole: torch's OpenMP runtime was not found (every call runs in one piece)"
    threads = torch.get_num_threads() if THREADS is None else THREADS
    if threads <= 1:
        return "whole: 1 thread (torch.get_num_threads(); more threads split the rows)"
    return f"split: up to {threads} chunks in torch's OpenMP team"
