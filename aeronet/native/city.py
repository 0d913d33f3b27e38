"""The city's indexed slab query in C (``city_slab.c``): ``CityGeometry._blocked_indexed_cm``'s
answers for piece sets of rectangles, without its ~40 torch operations per query.

A look-ahead map asks the LoS of ~93k links per slot at the main job's config (128
environments x 33 candidates x 22 users) and the movers' steps ask segment tests every slot;
the torch query answers them in a few dozen vector operations over gathered candidates, a
quarter of a training's collection. The C loop walks the same candidate tables per link,
tests a candidate only while the link could reach it and stops at the first hit.

The answers are the torch query's: the same slab arithmetic in float, in its order, on the
same candidates or on all pieces where the table cannot answer (the candidates both leave out
provably miss). It is used where that holds: float32 on the CPU, every piece a rectangle (a
city with other convex pieces keeps torch's query, whose Cyrus-Beck stage it would need), and
torch's ``addcmul`` one fused multiply-add, as C's ``fmaf`` is (checked on first use against
torch on a probe set). ``AERONET_NATIVE=0`` turns it off; :func:`status` says which runs.
"""

from __future__ import annotations

import ctypes
import math
from typing import Any

import numpy as np
import torch

from aeronet.city.los_index import Z_REF_M
from aeronet.native import build, parallel

_KERNEL = "city_slab"
_STATE: dict[str, object] = {}
_f32p = ctypes.POINTER(ctypes.c_float)
#: Fewest links a thread's share of :func:`blocked_pairs` gets (~1 us per 20 links here).
PAIRS_PER_CHUNK = 4096


def _ptr(a: np.ndarray) -> ctypes._Pointer:
    return a.ctypes.data_as(_f32p)


def _declare(lib: ctypes.CDLL) -> None:
    i64, f32 = ctypes.c_int64, ctypes.c_float
    lib.aeronet_fma.argtypes = [i64, _f32p, _f32p, _f32p, _f32p]
    lib.aeronet_fma.restype = None
    lib.aeronet_slab_indexed.argtypes = [
        i64, ctypes.c_int, _f32p, _f32p, f32, f32, f32, i64, i64, i64, f32, f32, i64,
        _f32p, i64, _f32p, ctypes.c_void_p,
    ]  # fmt: skip
    lib.aeronet_slab_indexed.restype = ctypes.c_int
    lib.aeronet_slab_pairs.argtypes = [
        i64, i64, i64, i64, ctypes.c_void_p, ctypes.c_void_p, f32, f32, f32, i64, i64, i64, f32, f32,
        i64, _f32p, i64, _f32p, ctypes.c_void_p,
    ]  # fmt: skip
    lib.aeronet_slab_pairs.restype = ctypes.c_int


def _probe_mismatch(lib: ctypes.CDLL) -> str | None:
    """Where C's ``fmaf`` and torch's ``addcmul`` differ on a probe set, or None: element by
    element, and broadcast as the slab stage calls it (a ``(P, 1)`` box column)."""
    g = np.random.default_rng(20261222)
    n = 1 << 14
    a, b, c = (
        (g.standard_normal(n) * 10.0 ** g.uniform(-3, 3, n)).astype(np.float32) for _ in range(3)
    )
    want = torch.addcmul(*(torch.from_numpy(x) for x in (a, b, c))).numpy()
    got = np.empty_like(a)
    lib.aeronet_fma(n, _ptr(a), _ptr(b), _ptr(c), _ptr(got))
    if not np.array_equal(got, want):
        return f"torch's addcmul is not one fused multiply-add ({int((got != want).sum())} of {n})"
    col = b[:64, None].copy()  # (P, 1) against (n,) rows
    want = torch.addcmul(
        torch.from_numpy(a[:512]), torch.from_numpy(col), torch.from_numpy(c[:512])
    )
    bb = np.broadcast_to(col, (64, 512)).copy()
    aa, cc = (np.broadcast_to(x[:512], (64, 512)).copy() for x in (a, c))
    got = np.empty((64, 512), dtype=np.float32)
    lib.aeronet_fma(64 * 512, _ptr(aa), _ptr(bb), _ptr(cc), _ptr(got))
    if not np.array_equal(got, want.numpy()):
        return "torch's broadcast addcmul is not one fused multiply-add"
    return None


def _load() -> ctypes.CDLL | None:
    return build.load_checked(_KERNEL, _STATE, _declare, _probe_mismatch)


def kernel() -> ctypes.CDLL | None:
    """The checked kernel library (loaded, built and checked once per process), or None."""
    return build.once(_STATE, _load)


def status() -> str:
    """``"on"``, or why torch's query runs instead."""
    return "on" if kernel() is not None else f"off: {_STATE.get('reason', 'unknown')}"


#: Tests set this to False to run torch's query.
ENABLED = True


def _tables(ps: Any, index: Any, with_top: bool) -> dict[str, Any]:
    """The kernel's view of a piece set and its index (made once per index)."""
    key = ("native", with_top)
    hit = index._tables.get(key)
    if hit is not None and hit["ps"] is ps:
        return hit
    cols = [ps.x_lo, ps.x_hi, ps.y_lo, ps.y_hi] + ([ps.h] if with_top else [])
    f32 = np.float32
    if with_top:
        thr = index.kappa_req
        scale = f32(index.sectors / (2 * math.pi))
        extra = {"sectors": index.sectors, "z_ref": f32(Z_REF_M), "scale": scale}
    else:
        thr = index.dist_next
        extra = {"sectors": 1, "z_ref": f32(0.0), "scale": f32(0.0)}
    fields = index.fields.detach().cpu().numpy().astype(np.float32)  # (F, C, entries)
    thr = thr.detach().cpu().numpy().astype(np.float32)  # (C + 1, entries)
    c, entries = fields.shape[1], fields.shape[2]
    # Entry-major (entries, C + 1, 8): a link's candidates and thresholds share cache lines.
    table = np.zeros((entries, c + 1, 8), dtype=np.float32)
    table[:, :, 0] = thr.T
    table[:, :c, 1 : 1 + fields.shape[0]] = fields.transpose(2, 1, 0)
    tab = {
        "ps": ps,
        "ox": f32(index.origin[0]),
        "oy": f32(index.origin[1]),
        "inv_cell": f32(1.0 / index.cell_m),
        "nx": index.nx,
        "ny": index.ny,
        "cols": c,
        "table": table,
        "pieces": np.ascontiguousarray(
            torch.cat([col.reshape(1, -1) for col in cols]).detach().cpu().numpy(), dtype=f32
        ),
        **extra,
    }
    index._tables[key] = tab
    return tab


def _usable(ps: Any, *tensors: torch.Tensor) -> ctypes.CDLL | None:
    """The kernel, where the C loop applies to a query of ``tensors`` on ``ps``: turned on,
    float32 CPU tensors without grad, every piece a rectangle; else None."""
    if not ENABLED or ps.num_rect != ps.size:
        return None
    for t in tensors:
        if t.device.type != "cpu" or t.dtype != torch.float32 or t.requires_grad:
            return None
    return kernel()


def blocked_indexed(
    ps: Any, index: Any, at: torch.Tensor, dt: torch.Tensor, with_top: bool
) -> torch.Tensor | None:
    """``(N,)`` bool answers of ``CityGeometry._blocked_indexed_cm`` for component-major lower
    ends ``at`` and steps ``dt`` ``(k, N)``, or None where the C loop does not apply (then the
    caller runs torch's query): not float32 on the CPU, a piece that is not a rectangle, or a
    NaN / infinite coordinate in the query."""
    lib = _usable(ps, at, dt)
    if lib is None:
        return None
    tab = _tables(ps, index, with_top)
    n = at.shape[1]
    a = np.ascontiguousarray(at.numpy())
    d = np.ascontiguousarray(dt.numpy())
    out = torch.empty(n, dtype=torch.bool)
    rc = lib.aeronet_slab_indexed(
        n, 0 if with_top else 1, _ptr(a), _ptr(d), tab["ox"], tab["oy"], tab["inv_cell"],
        tab["nx"], tab["ny"], tab["sectors"], tab["z_ref"], tab["scale"], tab["cols"],
        _ptr(tab["table"]), ps.size, _ptr(tab["pieces"]), out.data_ptr(),
    )  # fmt: skip
    return None if rc else out


def blocked_pairs(ps: Any, index: Any, w: torch.Tensor, q: torch.Tensor) -> torch.Tensor | None:
    """``(E, U, K)`` bool answers of ``CityGeometry.links_blocked`` for users ``w (E, K, 3)``
    and UAVs ``q (E, U, 3)``: the links' rows made in C, block by block, instead of torch's
    ``(3, E U K)`` arrays; None where the C loop does not apply (as :func:`blocked_indexed`,
    and where a UAV is below a user: the caller's general path swaps those ends)."""
    lib = _usable(ps, w, q)
    if lib is None:
        return None
    tab = _tables(ps, index, True)
    w, q = w.contiguous(), q.contiguous()
    e, u, k = q.shape[0], q.shape[1], w.shape[1]
    out = torch.empty(e, u, k, dtype=torch.bool)
    # chunks of environments side by side in torch's threads (aeronet.native.parallel)
    parts = parallel.parts(e, max(1, PAIRS_PER_CHUNK // max(1, u * k)))
    rc = lib.aeronet_slab_pairs(
        parts, e, u, k, w.data_ptr(), q.data_ptr(), tab["ox"], tab["oy"], tab["inv_cell"],
        tab["nx"], tab["ny"], tab["sectors"], tab["z_ref"], tab["scale"], tab["cols"],
        _ptr(tab["table"]), ps.size, _ptr(tab["pieces"]), out.data_ptr(),
    )  # fmt: skip
    return None if rc else out
