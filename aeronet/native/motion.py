"""The motion rule's ``move`` in C (``motion.c``): :func:`aeronet.core.motion.move`'s answers
for float32 movers in a city of rectangles, without its ~90 torch operations per call.

Every slot moves ~28k ground movers at E = 1024 (22 users and 5 group reference points per
environment) and the UAVs; in torch the rule is a few dozen vector operations over all movers
and as many again over the few near a building, a third of a world step. The C loop makes
one pass over the movers (reflection, the clearance raster's skip test, the first try's
exact test through ``city_slab.c``'s indexed segment query, linked into the same library)
and a second over the movers whose first try was blocked: their retry headings and lengths
in C, ``cos`` and ``sin`` of the headings from torch (MKL's on torch's CPU wheels, not an
exported kernel).

The answers are torch's: the same float steps in its order (``-ffp-contract=off``), libm's
``hypotf`` where torch takes the hypot of strided columns (checked on first use against
torch on a probe set), and the slab query that :mod:`aeronet.native.city` checks. It is used
for float32 on the CPU in cities whose blocking pieces are all rectangles; elsewhere, and for
movers with a non-finite coordinate, torch's rule runs. ``AERONET_NATIVE=0`` turns it off;
:func:`status` says which runs.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from aeronet.native import build, parallel
from aeronet.native import city as native_city

_KERNEL = "motion"
_STATE: dict[str, object] = {}
_f32p = ctypes.POINTER(ctypes.c_float)
_vp = ctypes.c_void_p

#: Tests set this to False to run torch's rule.
ENABLED = True
#: Fewest movers a thread's share of the first tries gets (~30 ns a mover here), and fewest
#: tries of its share of the retries.
MOVERS_PER_CHUNK = 2048
RETRIES_PER_CHUNK = 1024
#: The rule's retry constants as torch casts them (``aeronet.core.motion``'s ``_PHI``, 2 pi).
_PHI32 = float(np.float32(0.6180339887498949))
_TWO_PI32 = float(np.float32(2.0 * math.pi))


class _World(ctypes.Structure):
    """``world_t`` of ``motion.c``: the area, the clearance raster and the segment table."""

    _fields_ = [
        ("lx", ctypes.c_float),
        ("ly", ctypes.c_float),
        ("clearance", _vp),
        ("cnx", ctypes.c_int64),
        ("cny", ctypes.c_int64),
        ("cell_inv", ctypes.c_float),
        ("margin", ctypes.c_float),
        ("ox", ctypes.c_float),
        ("oy", ctypes.c_float),
        ("tinv", ctypes.c_float),
        ("tnx", ctypes.c_int64),
        ("tny", ctypes.c_int64),
        ("cols", ctypes.c_int64),
        ("table", _vp),
        ("num_p", ctypes.c_int64),
        ("pieces", _vp),
    ]


def _declare(lib: ctypes.CDLL) -> None:
    i64, wp = ctypes.c_int64, ctypes.POINTER(_World)
    lib.aeronet_hypot.argtypes = [i64, _f32p, _f32p]
    lib.aeronet_hypot.restype = None
    lib.aeronet_move_first.argtypes = [i64, wp, i64, _vp, _vp, _vp, _vp, _vp, _vp, _vp]
    lib.aeronet_move_first.restype = ctypes.c_int
    lib.aeronet_move_retry.argtypes = [i64, wp, i64, i64] + [_vp] * 8
    lib.aeronet_move_retry.restype = ctypes.c_int
    f32 = ctypes.c_float
    lib.aeronet_move_headings.argtypes = [i64, i64, _vp, _vp, _vp, i64, i64, i64, f32, f32]
    lib.aeronet_move_headings.argtypes += [_vp, _vp, _vp]
    lib.aeronet_move_headings.restype = None


def _probe_mismatch(lib: ctypes.CDLL) -> str | None:
    """Where libm's ``hypotf`` and torch's hypot of strided columns (as the rule calls it)
    differ on a probe set, or None."""
    g = np.random.default_rng(20261222)
    n = 1 << 16
    xy = (g.uniform(-1, 1, (n, 2)) * 10.0 ** g.uniform(-6, 4, (n, 2))).astype(np.float32)
    xy[:64] = 0.0
    xy[64:128, 0] = 0.0
    xy[128:192] = np.float32(3.0)  # equal legs
    t = torch.from_numpy(xy)
    want = torch.hypot(t[:, 0], t[:, 1]).numpy()
    got = np.empty(n, dtype=np.float32)
    lib.aeronet_hypot(n, xy.ctypes.data_as(_f32p), got.ctypes.data_as(_f32p))
    if not np.array_equal(got, want):
        return f"torch's hypot is not libm's hypotf ({int((got != want).sum())} of {n})"
    return None


def _load() -> ctypes.CDLL | None:
    if native_city.kernel() is None:  # the segment query it links must hold too
        _STATE["reason"] = f"the city query is {native_city.status()}"
        return None
    return build.load_checked(_KERNEL, _STATE, _declare, _probe_mismatch)


def kernel() -> ctypes.CDLL | None:
    """The checked kernel library (loaded, built and checked once per process), or None."""
    return build.once(_STATE, _load)


def status() -> str:
    """``"on"``, or why torch's rule runs instead."""
    return "on" if kernel() is not None else f"off: {_STATE.get('reason', 'unknown')}"


def _world(obs: Any, area_m: tuple[float, float]) -> tuple[_World, list] | None:
    """The kernel's view of an :class:`~aeronet.core.motion.Obstacles` (made once per
    obstacle set), or None where its blocking pieces are not all rectangles."""
    hit = obs.native.get("world")
    if hit is not None:
        return hit if hit[0] is not None else None
    city = obs.city
    ps = city._pieces(obs.min_height_m)
    if ps is None or ps.num_rect != ps.size or city.dtype != torch.float32:
        obs.native["world"] = (None, [])
        return None
    tab = native_city._tables(ps, city._segment_index(ps), False)
    clearance = np.ascontiguousarray(obs.clearance_m.detach().cpu().numpy(), dtype=np.float32)
    f32 = np.float32
    world = _World(
        f32(area_m[0]), f32(area_m[1]), clearance.ctypes.data, obs.nx, obs.ny,
        f32(obs.inv_cell), f32(obs.margin_m), tab["ox"], tab["oy"], tab["inv_cell"],
        tab["nx"], tab["ny"], tab["cols"], tab["table"].ctypes.data, ps.size,
        tab["pieces"].ctypes.data,
    )  # fmt: skip
    obs.native["world"] = (world, [clearance, tab])  # the arrays the pointers refer to
    return obs.native["world"]


def _factors(shrink: float, retries: int) -> torch.Tensor:
    """``shrink ** (r + 1)`` for ``r < retries``, float32, as the rule's ``retry_steps``
    computes it (torch's pow), cached."""
    key = ("factors", float(shrink), int(retries))
    hit = _STATE.get(key)
    if hit is None:
        r = torch.arange(retries, dtype=torch.float32)
        hit = _STATE[key] = shrink ** (r + 1)
    return hit  # type: ignore[return-value]


def move(
    obs: Any,
    area_m: tuple[float, float],
    a: torch.Tensor,
    s: torch.Tensor,
    active: torch.Tensor | None,
    retries: int,
    retry_steps: Callable[[torch.Tensor], torch.Tensor],
    retry_draws: Callable[[], torch.Tensor] | None = None,
    shrink: float = 0.5,
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """:func:`aeronet.core.motion.move`'s ``new (N, 2)`` and ``blocked (N,)`` for flat movers
    ``a``, masked displacements ``s`` ``(N, 2)`` and ``active (N,)`` (or None); None where the
    C loop does not apply (then the caller runs torch's rule).

    The retries of the movers whose first try is blocked: with ``retry_draws() -> (E, M)``
    (the rule's retry uniforms) their headings and lengths come from C and only ``cos`` and
    ``sin`` from torch; else ``retry_steps(idx) -> (n, retries, 2)`` gives the steps."""
    if not ENABLED or a.device.type != "cpu" or a.dtype != torch.float32:
        return None
    if s.dtype != torch.float32 or a.requires_grad or s.requires_grad:
        return None
    lib = kernel()
    if lib is None:
        return None
    hit = _world(obs, area_m)
    if hit is None:
        return None
    world = ctypes.byref(hit[0])
    n = a.shape[0]
    a, s = a.contiguous(), s.contiguous()
    act = None if active is None else active.reshape(-1).contiguous()
    new = torch.empty(n, 2, dtype=torch.float32)
    blocked = torch.empty(n, dtype=torch.bool)
    pend = torch.empty(max(n, 1), dtype=torch.int64)
    ap, sp, np_, bp = a.data_ptr(), s.data_ptr(), new.data_ptr(), blocked.data_ptr()
    count = ctypes.c_int64(0)
    # movers in chunks side by side in torch's threads (aeronet.native.parallel)
    rc = lib.aeronet_move_first(
        parallel.parts(n, MOVERS_PER_CHUNK), world, n, ap, sp,
        None if act is None else act.data_ptr(), np_, bp, pend.data_ptr(), ctypes.byref(count),
    )  # fmt: skip
    if rc:
        return None
    m = count.value
    idx = pend[:m]
    if not m or retries <= 0:
        return new, blocked
    draws = None if retry_draws is None else retry_draws()
    steps = length = cos = sin = None
    if draws is not None and draws.dim() == 2 and draws.dtype == torch.float32:
        theta = torch.empty(m, retries, dtype=torch.float32)
        length = torch.empty(m, retries, dtype=torch.float32)
        factors = _factors(shrink, retries)
        lib.aeronet_move_headings(
            m, retries, idx.data_ptr(), sp, draws.data_ptr(), draws.shape[1], draws.stride(0),
            draws.stride(1), _PHI32, _TWO_PI32, factors.data_ptr(), theta.data_ptr(),
            length.data_ptr(),
        )  # fmt: skip
        cos, sin = torch.cos(theta), torch.sin(theta)
    else:
        steps = retry_steps(idx).contiguous()
        if steps.dtype != torch.float32 or not bool(torch.isfinite(steps).all()):
            return None
    rc = lib.aeronet_move_retry(
        parallel.parts(m, max(1, RETRIES_PER_CHUNK // retries)), world, m, retries, idx.data_ptr(), _p(steps), _p(length), _p(cos), _p(sin), ap,
        np_, bp,
    )  # fmt: skip
    return None if rc else (new, blocked)


def _p(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()
