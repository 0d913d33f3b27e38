"""The ``exact`` allocator's solve in C (``exact.c``): the torch reference's bits, row by row.

:func:`aeronet.allocation.exact.solve` makes ~1,000 small torch operations per call (its price
searches: a bracket, ten Illinois steps and three exact evaluations, each a dozen operations on
``(N, K)`` tensors); at E = 256 that is ~25 ms of a 28 ms env step, nearly all of it per-op
overhead. The C loop runs the same operations on one row at a time.

Bits: the transcendentals are the kernels torch itself calls on its AVX2 CPU wheels (MKL's
``vdExp`` / ``vdLn`` / ``vdLog2``, exported in their Fortran form ``VDEXP_`` ..., and Sleef's
``log1pd4_u10avx2`` / ``expm1d4_u10avx2``; ``asinh`` is glibc's, as torch's is), handed in by
address; the rest is IEEE double arithmetic in the reference's order, with torch's
conventions (see ``exact.c``). The loader compares the primitives with torch's, and the
allocator (:func:`aeronet.allocation.exact.native_kernel`, which owns the reference) whole
solves, before the kernel is used; on AVX-512 torch (8-lane sums), without the symbols or a
compiler, or with ``AERONET_NATIVE=0``, there is no kernel and the allocator keeps torch's
solve. :func:`aeronet.allocation.exact.native_status` says which runs.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable

import numpy as np
import torch

from aeronet.allocation import common
from aeronet.allocation.common import Problem
from aeronet.interfaces import Budget
from aeronet.native import build, parallel

_KERNEL = "exact"
_STATE: dict[str, object] = {}
_vp = ctypes.c_void_p
#: torch's kernels for exp, ln, log2, log1p, expm1 (float64, AVX2 CPU wheels), in that order.
_SYMBOLS = ("VDEXP_", "VDLN_", "VDLOG2_", "Sleef_log1pd4_u10avx2", "Sleef_expm1d4_u10avx2")
_TORCH_FNS = (torch.exp, torch.log, torch.log2, torch.log1p, torch.expm1, torch.asinh)

#: Tests set this to False to solve with torch.
ENABLED = True
#: Fewest cells a thread's share of :func:`solve` gets (a cell costs ~2-4 us here).
CELLS_PER_CHUNK = 64


def _declare(lib: ctypes.CDLL) -> None:
    i64, f64, i32 = ctypes.c_int64, ctypes.c_double, ctypes.c_int
    lib.aeronet_exact_set.argtypes = [_vp] * 5
    lib.aeronet_exact_set.restype = None
    lib.aeronet_exact_probe.argtypes = [i32, i64, _vp, _vp]
    lib.aeronet_exact_probe.restype = None
    lib.aeronet_exact_solve.argtypes = [
        i64, i64, i64, _vp, _vp, _vp, f64, f64, f64, f64, i32, i32,
        _vp, i64, f64, _vp, i64, f64, _vp, _vp, _vp, _vp, _vp, _vp,
    ]  # fmt: skip
    lib.aeronet_exact_solve.restype = i32
    lib.aeronet_row_sums.argtypes = [i64, i64, _vp, _vp]
    lib.aeronet_row_sums.restype = None


def _aligned(x: np.ndarray) -> np.ndarray:
    """A C-contiguous float64 copy of ``x`` whose data starts on a 64-byte boundary."""
    buf = np.empty(x.size + 8, dtype=np.float64)
    start = (-buf.ctypes.data % 64) // 8
    out = buf[start : start + x.size].reshape(x.shape)
    out[...] = x
    return out


def _tables() -> tuple[np.ndarray, float, np.ndarray, float]:
    """The allocator's two interpolation tables as C reads them, one record per entry:
    ``(ln g, its difference)`` and ``(bandwidth per bit, difference, a * power per bit,
    difference)`` (kept alive in the state)."""
    if "tables" not in _STATE:
        *g_cols, g_step = common._tables("gamma", torch.device("cpu"))
        *c_cols, c_step = common._tables("costs", torch.device("cpu"))
        # One record per entry (a lookup reads one cache line), 64-byte aligned.
        g, c = (_aligned(torch.stack(cols, 1).numpy()) for cols in (g_cols, c_cols))
        _STATE["tables"] = (g, float(g_step), c, float(c_step))
    return _STATE["tables"]  # type: ignore[return-value]


def probe_problems() -> list[tuple[torch.Tensor, torch.Tensor, Budget]]:
    """Cells that reach every stage of the solve: QoS met, resource slack, infeasible,
    fronthaul-bound, hopeless users, empty cells, ties and single users (gains in Hz/W)."""
    g = torch.Generator().manual_seed(20261222)
    out = []
    for k, scale, cap_mbps in ((22, 1.0, 40.0), (22, 1e-3, 40.0), (7, 1e2, 9.0), (1, 1.0, 40.0),
                               (3, 1e-1, 2.5), (23, 3e-2, 40.0)):  # fmt: skip
        gain = 10.0 ** (torch.rand(48, k, generator=g, dtype=torch.float64) * 6.0 - 3.0) * scale
        gain[0, :] = 0.0
        gain[1, 0] = 1e-12
        gain[2, :] = gain[2, :1]  # ties
        active = torch.rand(48, k, generator=g) < 0.85
        active[3, :] = False
        budget = Budget(20e6, 1.0, 1e6, cap_mbps * 1e6)  # bandwidth, power, R_min, C_f
        out.append((gain * 1e9, active, budget))
    return out


def _probe_mismatch(lib: ctypes.CDLL) -> str | None:
    """What differs between the kernel's primitives (transcendentals, row sums) and torch's on
    a probe set, or None. Whole solves are compared by the allocator
    (:func:`aeronet.allocation.exact.native_kernel`), which owns the reference."""
    if torch.backends.cpu.get_cpu_capability() != "AVX2":
        capability = torch.backends.cpu.get_cpu_capability()
        return f"torch's CPU kernels are {capability}; the C solve replays AVX2's"
    addrs = [build.torch_symbol(s) for s in _SYMBOLS]
    if any(a is None for a in addrs):
        missing = [s for s, a in zip(_SYMBOLS, addrs) if a is None]
        return f"torch's library exports no {', '.join(missing)}"
    lib.aeronet_exact_set(*addrs)
    g = np.random.default_rng(20261222)
    x = np.concatenate(
        [g.normal(0.0, 30.0, 4099), 10.0 ** g.uniform(-300, 300, 4099), g.uniform(-1, 1, 999),
         [0.0, -0.0, 1e-300, 5e-324, 700.0, 710.0, 800.0, -745.0, -800.0, np.inf, -np.inf]]
    )  # fmt: skip
    for which, fn in enumerate(_TORCH_FNS):
        xs = np.abs(x) if which in (1, 2, 3) else x
        with np.errstate(all="ignore"):
            want = fn(torch.from_numpy(xs)).numpy()
        got = np.empty_like(xs)
        lib.aeronet_exact_probe(which, xs.size, xs.ctypes.data, got.ctypes.data)
        same = (got == want) | (np.isnan(got) & np.isnan(want))
        if not same.all():
            return f"{fn.__name__} differs from torch's on {int((~same).sum())} of {xs.size} probes"
        # The kernel gives an entry the same value wherever it sits; so must torch (a scalar
        # loop for the last partial vector block would make a row's tail differ).
        for n in range(1, 10):
            part = torch.from_numpy(xs[n : 2 * n].copy())
            if not np.array_equal(fn(part).numpy(), want[n : 2 * n], equal_nan=True):
                return f"torch's {fn.__name__} of {n} entries differs from its vector blocks"
    for n in (1, 3, 4, 5, 21, 22, 23, 64, 255, 256, 300):
        rows = g.uniform(0.0, 1.0, (9, n)) * 10.0 ** g.uniform(-6, 2, (9, 1))
        got = np.empty(rows.shape[0])
        lib.aeronet_row_sums(rows.shape[0], n, rows.ctypes.data, got.ctypes.data)
        if not np.array_equal(got, torch.from_numpy(rows).sum(1).numpy()):
            return f"the row sum of {n} entries differs from torch's"
    return None


def _load() -> ctypes.CDLL | None:
    return build.load_checked(_KERNEL, _STATE, _declare, _probe_mismatch)


def kernel() -> ctypes.CDLL | None:
    """The kernel library (built, loaded and its primitives checked once per process), or
    None. Its whole solves are checked by :func:`checked_kernel`."""
    if not ENABLED:
        return None
    return build.once(_STATE, _load)


def checked_kernel(compare: Callable[[ctypes.CDLL], str | None]) -> ctypes.CDLL | None:
    """:func:`kernel` once ``compare(lib)`` (the allocator's comparison of whole solves with
    its torch reference, run once per process) found no difference, else None; a difference
    turns the kernel off with the reason in :func:`status`."""
    lib = kernel()
    if lib is not None and not _STATE.get("solves_checked"):
        bad = compare(lib)
        if bad is not None:
            _STATE["lib"], _STATE["reason"] = None, bad
            return None
        _STATE["solves_checked"] = True
    return lib


def status() -> str:
    """``"on"`` (the primitives matched; the allocator's solve check may still refuse it), or
    why not."""
    if not ENABLED:
        return "off: turned off by the caller"
    return "on" if kernel() is not None else f"off: {_STATE.get('reason', 'unknown')}"


def solve(
    prob: Problem,
    newton_iters: int,
    search_iters: int,
    ln_h3: float,
    lib: ctypes.CDLL | None = None,
) -> tuple[torch.Tensor, ...]:
    """:func:`aeronet.allocation.exact.solve` on a CPU problem (``ln_h3``: its price guess
    constant ``_LN_H3``), in the original user order: ``(b, p, slack, rate, targets)`` as
    ``(N, K)`` float64 tensors and ``level (N,)`` int64 (0 QoS met, 1 resource slack, 2
    infeasible), the same bits as the reference's outputs unsorted."""
    lib = lib if lib is not None else kernel()
    assert lib is not None, "the C solve is not available (see aeronet.native.exact.status())"
    m, k = prob.a.shape
    a = np.ascontiguousarray(prob.a.numpy(), dtype=np.float64)
    actf = np.ascontiguousarray(prob.actf.numpy(), dtype=np.float64)
    n = np.ascontiguousarray(prob.n_act.numpy(), dtype=np.float64)
    g_tab, g_step, c_tab, c_step = _tables()
    outs = [np.empty((m, k), dtype=np.float64) for _ in range(5)]
    level = np.empty(m, dtype=np.int64)
    # Every cell is solved on its own (the reference's batch-wide branches only skip work):
    # chunks of cells run side by side in torch's threads (aeronet.native.parallel).
    rc = lib.aeronet_exact_solve(
        parallel.parts(m, CELLS_PER_CHUNK), m, k, a.ctypes.data, actf.ctypes.data,
        n.ctypes.data, float(prob.rate_min), float(prob.slack_max), float(prob.cap),
        float(ln_h3), int(newton_iters), int(search_iters), g_tab.ctypes.data, g_tab.shape[0],
        g_step, c_tab.ctypes.data, c_tab.shape[0], c_step, *(o.ctypes.data for o in outs),
        level.ctypes.data,
    )  # fmt: skip
    if rc != 0:
        raise MemoryError(f"the C exact solve could not allocate scratch for {k} users")
    return (*(torch.from_numpy(o) for o in outs), torch.from_numpy(level))
