"""The counter-based RNG's hashes and uniforms in C (``rng.c``): the numpy path's bits of
:class:`aeronet.core.rng.BatchedRNG` in one pass.

A slot draws a dozen streams (mobility steps, join / leave coins, fading, the look-ahead's
forks), ~80k values per slot at E = 1024; numpy's path hashes them in ~12 passes over uint64
temporaries, the C loop in one. The arithmetic is wrapping uint64 (numpy's) and one rounding
to the draw's precision, so the values are the same by construction; the loader still
compares it with an independent Python reference before first use. ``AERONET_NATIVE=0`` turns it off (numpy then
draws); :func:`status` says which runs.
"""

from __future__ import annotations

import ctypes

import numpy as np
import torch

from aeronet.native import build, parallel

_KERNEL = "rng"
_STATE: dict[str, object] = {}
_vp = ctypes.c_void_p

#: Tests set this to False to draw with numpy.
ENABLED = True
#: Fewest draws a thread's share of a call gets (~1 ns a draw).
DRAWS_PER_CHUNK = 1 << 15


def _declare(lib: ctypes.CDLL) -> None:
    i64, u64 = ctypes.c_int64, ctypes.c_uint64
    lib.aeronet_rng_draw.argtypes = [i64, ctypes.c_int, i64, i64, _vp, _vp, u64, _vp, _vp]
    lib.aeronet_rng_draw.restype = None


#: ``aeronet_rng_draw``'s kinds.
_BITS, _F32, _F64, _FIELDS24 = 0, 1, 2, 3


def _draw(
    lib: ctypes.CDLL, kind: int, e: int, n: int, key: int, counter: int, sid: int,
    out1: int, out2: int | None = None, parts: int | None = None,
) -> None:  # fmt: skip
    """Draw ``kind`` ``(e, n)`` into ``out1`` (and ``out2``) from the key and counter vectors
    at those addresses; environments in chunks side by side in torch's threads
    (:mod:`aeronet.native.parallel`; a draw is a hash of its environment's key and counter
    and its index, so any split gives the same bits)."""
    if parts is None:
        parts = parallel.parts(e, max(1, DRAWS_PER_CHUNK // max(1, n)))
    lib.aeronet_rng_draw(parts, kind, e, n, key, counter, sid, out1, out2)


_MASK = (1 << 64) - 1
_GOLDEN, _M1, _M2, _STREAM_MULT = (
    0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 0x100000001B3,
)  # fmt: skip


def _mix(z: int) -> int:
    """SplitMix64's mixing on a Python int (the probe's independent reference)."""
    z ^= z >> 30
    z = (z * _M1) & _MASK
    z ^= z >> 27
    z = (z * _M2) & _MASK
    return z ^ (z >> 31)


def _reference(key: int, counter: int, sid: int, j: int) -> int:
    """Hash ``j`` of draw ``sid`` at ``(key, counter)``, as :mod:`aeronet.core.rng` defines it."""
    base = _mix((counter * _STREAM_MULT + sid + _GOLDEN) & _MASK) ^ key
    base = _mix((base + _GOLDEN) & _MASK)
    return _mix((base + j * _GOLDEN + _GOLDEN) & _MASK)


def _probe_mismatch(lib: ctypes.CDLL) -> str | None:
    """Where the C hashes and uniforms differ from an independent Python reference on a
    probe, or None (the tests compare them with numpy's path on larger draws)."""
    g = np.random.default_rng(20261222)
    e, n = 7, 29
    key = g.integers(0, 2**63, e, dtype=np.int64).view(np.uint64)
    counter = g.integers(0, 2**20, e, dtype=np.int64).view(np.uint64)
    key[0], counter[0] = np.uint64(_MASK), np.uint64(0)
    for sid in (0, 12345, (1 << 62) - 1):
        want = np.array(
            [[_reference(int(k), int(c), sid, j) for j in range(n)] for k, c in zip(key, counter)],
            dtype=np.uint64,
        )
        kc = (key.ctypes.data, counter.ctypes.data, sid)
        for parts in (1, 3):  # whole, and in uneven chunks side by side
            got = np.empty_like(want)
            _draw(lib, _BITS, e, n, *kc, got.ctypes.data, parts=parts)
            if not np.array_equal(got, want):
                return "the C hashes differ from the reference"
            for bits, ftype, kind in ((24, np.float32, _F32), (53, np.float64, _F64)):
                ref = (want >> np.uint64(64 - bits)).astype(ftype)
                ref += 0.5
                ref *= 2.0**-bits
                out = np.empty(want.shape, dtype=ftype)
                _draw(lib, kind, e, n, *kc, out.ctypes.data, parts=parts)
                if not np.array_equal(out, ref):
                    return f"the C {ftype.__name__} uniforms differ from numpy's rounding"
            fields = [np.empty(want.shape, dtype=np.float32) for _ in range(2)]
            _draw(lib, _FIELDS24, e, n, *kc, fields[0].ctypes.data, fields[1].ctypes.data, parts)
            for shift, got_f in ((40, fields[0]), (16, fields[1])):
                ref = ((want >> np.uint64(shift)) & np.uint64(0xFFFFFF)).astype(np.float32)
                ref += 0.5
                ref *= 2.0**-24
                if not np.array_equal(got_f, ref):
                    return "the C 24-bit field uniforms differ from numpy's rounding"
    return None


def _load() -> ctypes.CDLL | None:
    return build.load_checked(_KERNEL, _STATE, _declare, _probe_mismatch)


def kernel() -> ctypes.CDLL | None:
    """The checked kernel library (loaded, built and checked once per process), or None."""
    return build.once(_STATE, _load)


def status() -> str:
    """``"on"``, or why numpy draws instead."""
    return "on" if kernel() is not None else f"off: {_STATE.get('reason', 'unknown')}"


def _plain(key: torch.Tensor, counter: torch.Tensor) -> bool:
    """Whether the keys and counters are the contiguous CPU int64 vectors the loop reads."""
    return (
        key.device.type == "cpu"
        and key.dtype == counter.dtype == torch.int64
        and key.is_contiguous()
        and counter.is_contiguous()
        and key.shape == counter.shape
    )


def bits(key: torch.Tensor, counter: torch.Tensor, sid: int, n: int) -> torch.Tensor | None:
    """``(E, n)`` int64 hashes of draw ``sid`` (:meth:`BatchedRNG.bits`), or None (numpy's
    path then runs)."""
    lib = kernel() if ENABLED and _plain(key, counter) else None
    if lib is None:
        return None
    e = key.shape[0]
    out = torch.empty(e, n, dtype=torch.int64)
    _draw(lib, _BITS, e, n, key.data_ptr(), counter.data_ptr(), sid, out.data_ptr())
    return out


def uniform(
    key: torch.Tensor, counter: torch.Tensor, sid: int, n: int, dtype: torch.dtype
) -> torch.Tensor | None:
    """``(E, n)`` uniforms of draw ``sid`` in float64 for ``dtype`` float64, float32 for the
    others (:meth:`BatchedRNG.uniform` casts), or None (numpy's path then runs)."""
    lib = kernel() if ENABLED and _plain(key, counter) else None
    if lib is None:
        return None
    e, wide = key.shape[0], dtype == torch.float64
    out = torch.empty(e, n, dtype=torch.float64 if wide else torch.float32)
    kind = _F64 if wide else _F32
    _draw(lib, kind, e, n, key.data_ptr(), counter.data_ptr(), sid, out.data_ptr())
    return out


def fields24(
    key: torch.Tensor, counter: torch.Tensor, sid: int, n: int
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Two ``(E, n)`` float32 uniforms from each hash's 24-bit fields at bits 40-63 and 16-39
    (:meth:`BatchedRNG.uniform_fields24`), or None (torch's path then runs)."""
    lib = kernel() if ENABLED and _plain(key, counter) else None
    if lib is None:
        return None
    e = key.shape[0]
    u1, u2 = torch.empty(e, n, dtype=torch.float32), torch.empty(e, n, dtype=torch.float32)
    _draw(
        lib, _FIELDS24, e, n, key.data_ptr(), counter.data_ptr(), sid, u1.data_ptr(),
        u2.data_ptr(),
    )  # fmt: skip
    return u1, u2
