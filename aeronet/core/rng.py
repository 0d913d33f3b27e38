"""A counter-based random number generator, batched over environments.

Every value is a pure function of (environment key, slot counter, stream name, element index),
hashed with SplitMix64. Consequences the simulator relies on:

- environment i's draws do not depend on how many other environments share the batch, nor on
  which code paths the others took (no shared stream is consumed);
- a masked reset re-keys only the masked environments;
- the same seed gives the same values bit for bit on CPU (and the same integers on any device).

Streams are named (``"mobility.rp_step"``) so that plugins never collide; the name is hashed
once to a 63-bit integer. A stream may be drawn several times in one slot only with distinct
``index`` arguments (e.g. the retry number).
"""

from __future__ import annotations

import math
import zlib
from functools import lru_cache

import numpy as np
import torch

from aeronet.native import rng as native_rng

_MASK64 = (1 << 64) - 1


def signed64(value: int) -> int:
    """An unsigned 64-bit constant (any Python int, wrapped) as the signed int64 torch stores."""
    value &= _MASK64
    return value - (1 << 64) if value >= (1 << 63) else value


_s64 = signed64  # the old private name, kept for code written against it

_GOLDEN = signed64(0x9E3779B97F4A7C15)
_M1 = signed64(0xBF58476D1CE4E5B9)
_M2 = signed64(0x94D049BB133111EB)


def _shr(x: torch.Tensor, s: int) -> torch.Tensor:
    """Logical right shift of int64 (torch's >> is arithmetic)."""
    return (x >> s) & ((1 << (64 - s)) - 1)


def splitmix64(x: torch.Tensor) -> torch.Tensor:
    """SplitMix64 finaliser on an int64 tensor (wrapping arithmetic)."""
    return _mix_(x + _GOLDEN)


def _mix_(z: torch.Tensor) -> torch.Tensor:
    """SplitMix64's mixing of ``z = x + golden``, in place (one work buffer, no temporaries:
    ~1.7x faster than the expression form on CPU, the same bits)."""
    t = torch.empty_like(z)
    for shift, mult in ((30, _M1), (27, _M2), (31, None)):
        torch.bitwise_right_shift(z, shift, out=t)
        t &= (1 << (64 - shift)) - 1  # logical shift (torch's >> is arithmetic)
        z ^= t
        if mult is not None:
            z *= mult
    return z


def salted(seeds: torch.Tensor, salt: int) -> torch.Tensor:
    """``(E,)`` int64 seeds hashed with ``salt``: a family of seeds disjoint from ``seeds`` for
    each salt (e.g. a planner's own stream keyed from the world's episode seeds)."""
    return splitmix64(seeds ^ signed64(salt))


def mix_int(*values: int) -> int:
    """Hash Python integers to one int64 with the same SplitMix64 (host side)."""
    acc = 0
    for v in values:
        acc = int(splitmix64(torch.tensor([signed64(acc ^ signed64(v))], dtype=torch.int64))[0])
    return acc


_U64 = np.uint64
_GOLDEN_U, _M1_U, _M2_U = (_U64(v & _MASK64) for v in (_GOLDEN, _M1, _M2))
_STREAM_MULT_U = _U64(0x100000001B3)


def _mix_np_(z: np.ndarray) -> np.ndarray:
    """:func:`_mix_` on a uint64 numpy array, in place: numpy's ``>>`` on uint64 is logical
    and its uint64 products wrap, so the bits are torch's int64 ones (CPU: ~1.5x faster, one
    operation fewer per round, and ~1 us instead of ~4 us per call on the ``(E,)`` keys)."""
    t = np.empty_like(z)
    np.right_shift(z, _U64(30), out=t)
    z ^= t
    z *= _M1_U
    np.right_shift(z, _U64(27), out=t)
    z ^= t
    z *= _M2_U
    np.right_shift(z, _U64(31), out=t)
    z ^= t
    return z


#: Draws on the CPU hash in C (:mod:`aeronet.native.rng`) or, where that does not run, numpy
#: (False: torch everywhere, as on other devices; the tests compare the paths).
NUMPY_ON_CPU = True

_OFFSETS: dict[tuple[int, str], torch.Tensor] = {}


def _element_offsets(n: int, device: torch.device) -> torch.Tensor:
    """``i * golden + golden`` for ``i < n`` (int64, wrapping), cached per size and device."""
    key = (n, str(device))
    if key not in _OFFSETS:
        if len(_OFFSETS) > 256:
            _OFFSETS.clear()
        _OFFSETS[key] = torch.arange(n, dtype=torch.int64, device=device) * _GOLDEN + _GOLDEN
    return _OFFSETS[key]


@lru_cache(maxsize=4096)
def stream_id(name: str) -> int:
    """A stable 63-bit id for a stream name (crc32 of two halves, not Python's salted hash)."""
    raw = name.encode()
    return ((zlib.crc32(raw) << 31) ^ zlib.crc32(raw[::-1] + b"#")) & ((1 << 62) - 1)


def _draw_id(stream: str, index: int) -> int:
    """The id of draw ``index`` of ``stream`` in a slot (hashed with the key and counter)."""
    return stream_id(stream) ^ (index * 0x1000193)


class BatchedRNG:
    """Per-environment keys and slot counters; draws are stateless hashes of them.

    Attributes:
        key: ``(E,)`` int64, one key per environment (set by :meth:`reseed`).
        counter: ``(E,)`` int64, slots since that environment's last reseed.
    """

    def __init__(self, num_envs: int, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.key = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.counter = torch.zeros(num_envs, dtype=torch.int64, device=self.device)

    @property
    def num_envs(self) -> int:
        return self.key.shape[0]

    def reseed(self, episode_seed: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Re-key the environments in ``mask`` (all if None) from ``episode_seed`` ``(E,)`` int64."""
        new_key = salted(episode_seed.to(self.device, torch.int64), 0xA5A5F00D)
        if mask is None:
            self.key.copy_(new_key)
            self.counter.zero_()
        else:
            self.key.copy_(torch.where(mask, new_key, self.key))
            self.counter.copy_(torch.where(mask, torch.zeros_like(self.counter), self.counter))

    def advance(self) -> None:
        """Move every environment to its next slot."""
        self.counter.add_(1)

    def fork(self, salt: int, repeats: int = 1) -> BatchedRNG:
        """A new generator of ``E * repeats`` rows: row ``i * repeats + j`` has environment
        ``i``'s counter and its key hashed with ``salt``.

        Its draws never coincide with this generator's (a look-ahead that draws statistical
        LoS must not peek at the world's draw), and they are reproducible per environment and
        slot. This generator is not changed.
        """
        out = BatchedRNG(self.num_envs * repeats, self.device)
        out.key.copy_(salted(self.key, salt).repeat_interleave(repeats))
        out.counter.copy_(self.counter.repeat_interleave(repeats))
        return out

    def bits(self, stream: str, shape: tuple[int, ...], index: int = 0) -> torch.Tensor:
        """Raw int64 hashes ``(E, *shape)`` for ``stream`` at the current slot."""
        sid, n = _draw_id(stream, index), math.prod(shape)
        if self.device.type == "cpu" and NUMPY_ON_CPU:
            out = native_rng.bits(self.key, self.counter, sid & _MASK64, n)  # C, where it runs
            if out is None:
                out = torch.from_numpy(self._bits_numpy(sid, n).view(np.int64))
            return out.reshape((self.num_envs, *shape))
        base = splitmix64(self.key ^ splitmix64(self.counter * 0x100000001B3 + sid))  # (E,)
        # (base + i golden) + golden, summed in the other order (wrapping: the same bits).
        out = _mix_(base[:, None] + _element_offsets(n, self.device)[None, :])
        return out.reshape((self.num_envs, *shape))

    def _bits_numpy(self, sid: int, n: int) -> np.ndarray:
        """:meth:`bits` on the CPU in numpy (the same operations on uint64), ``(E, n)``."""
        key = self.key.numpy().view(np.uint64)
        inner = self.counter.numpy().view(np.uint64) * _STREAM_MULT_U
        inner += _U64(sid & _MASK64)
        inner += _GOLDEN_U
        base = _mix_np_(inner)
        base ^= key
        base += _GOLDEN_U
        base = _mix_np_(base)
        offsets = _element_offsets(n, self.device).numpy().view(np.uint64)
        return _mix_np_(base[:, None] + offsets[None, :])

    def uniform(
        self,
        stream: str,
        shape: tuple[int, ...],
        dtype: torch.dtype = torch.float32,
        index: int = 0,
    ) -> torch.Tensor:
        """Uniform draws in the open interval (0, 1), shape ``(E, *shape)``."""
        bits = 53 if dtype == torch.float64 else 24
        if self.device.type == "cpu" and NUMPY_ON_CPU:  # the same exact steps in C or numpy
            sid, n = _draw_id(stream, index), math.prod(shape)
            fast = native_rng.uniform(self.key, self.counter, sid & _MASK64, n, dtype)
            if fast is not None:
                return fast.reshape((self.num_envs, *shape)).to(dtype)
            h = self._bits_numpy(_draw_id(stream, index), math.prod(shape))
            h >>= _U64(64 - bits)
            mant = h.astype(np.float64 if dtype == torch.float64 else np.float32)
            mant += 0.5
            mant *= 2.0**-bits
            return torch.from_numpy(mant).reshape((self.num_envs, *shape)).to(dtype)
        h = self.bits(stream, shape, index)
        h.bitwise_right_shift_(64 - bits).bitwise_and_((1 << bits) - 1)  # logical shift
        mant = h.to(torch.float64 if dtype == torch.float64 else torch.float32)
        return mant.add_(0.5).mul_(2.0**-bits).to(dtype)

    def uniform_fields24(
        self, stream: str, shape: tuple[int, ...]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Two float32 uniforms in (0, 1) per element, ``(E, *shape)`` each, from the two
        disjoint 24-bit fields (bits 40-63 and 16-39) of one hash of ``stream``: half the
        hashing of two draws, and 24 bits is all a float32 uniform holds."""
        if self.device.type == "cpu" and NUMPY_ON_CPU:
            sid = _draw_id(stream, 0) & _MASK64
            fast = native_rng.fields24(self.key, self.counter, sid, math.prod(shape))
            if fast is not None:
                return fast[0].reshape((self.num_envs, *shape)), fast[1].reshape(
                    (self.num_envs, *shape)
                )
        h = self.bits(stream, shape)
        scale = 2.0**-24
        u1 = ((h >> 40) & 0xFFFFFF).to(torch.float32).add_(0.5).mul_(scale)
        u2 = ((h >> 16) & 0xFFFFFF).to(torch.float32).add_(0.5).mul_(scale)
        return u1, u2

    def normal(
        self,
        stream: str,
        shape: tuple[int, ...],
        dtype: torch.dtype = torch.float32,
        index: int = 0,
    ) -> torch.Tensor:
        """Standard normal draws ``(E, *shape)`` (Box-Muller on two uniform streams)."""
        u1 = self.uniform(stream + "#bm1", shape, dtype, index)
        u2 = self.uniform(stream + "#bm2", shape, dtype, index)
        return torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2.0 * torch.pi * u2)
