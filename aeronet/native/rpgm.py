"""The hybrid RPGM mobility's elementwise steps in C (``rpgm.c``): the passes of
:meth:`aeronet.mobility.hybrid.HybridRpgm.step` between the calls it leaves to torch.

A slot of the paper's users is ~150 torch operations on ``(E, K)`` tensors (steps, the RPs'
aims, offsets, the leave rule, the pull back, the cap, the join rule, deviations), each a few
microseconds of overhead at any E. Four C passes replace all of them but the ones whose bits
are not IEEE arithmetic: ``cos`` and ``sin`` of the headings, the two ``sqrt`` calls (torch's
float32 ``sqrt`` is MKL's and not correctly rounded: 1 ulp off on ~17 % of inputs, measured)
and the motion rule's ``move``, which stay torch's (or their own C loops). The rest is IEEE
float arithmetic in torch's order, so the values are the same by construction; the tests
compare whole traces. Used for float32 on the CPU with the built-in membership rules
(``distance_probabilistic``, ``fixed``); ``AERONET_NATIVE=0`` turns it off.
"""

from __future__ import annotations

import ctypes

import torch

from aeronet.native import build, parallel

_KERNEL = "rpgm"
_STATE: dict[str, object] = {}
_vp = ctypes.c_void_p

#: Tests set this to False to run torch's step.
ENABLED = True
#: Fewest environments a thread's share of a pass gets (~0.1 us an environment a pass here).
ENVS_PER_CHUNK = 256

#: Rule codes of ``rpgm.c``.
DISTANCE, FIXED, FIXED_UNBOUNDED = 0, 1, 2


class Params(ctypes.Structure):
    """``rpgm_t`` of ``rpgm.c``: sizes and the scalars as torch casts them (float32)."""

    _fields_ = [
        ("e", ctypes.c_int64),
        ("k", ctypes.c_int64),
        ("g", ctypes.c_int64),
        ("nu", ctypes.c_int64),
        ("lx", ctypes.c_float),
        ("ly", ctypes.c_float),
        ("step_max", ctypes.c_float),
        ("radius", ctypes.c_float),
        ("r2", ctypes.c_float),
        ("p_leave", ctypes.c_float),
        ("p_join", ctypes.c_float),
        ("cap", ctypes.c_float),
        ("cap2", ctypes.c_float),
        ("rule", ctypes.c_int),
    ]


def _load() -> ctypes.CDLL | None:
    lib = build.load_for_cpu(_KERNEL, _STATE)
    if lib is None:
        return None
    pp = ctypes.POINTER(Params)
    for name, n_ptr in (("a1", 15), ("a2", 9), ("a3", 8), ("b", 8)):
        fn = getattr(lib, f"aeronet_rpgm_{name}")
        fn.argtypes = [ctypes.c_int64, pp] + [_vp] * n_ptr
        fn.restype = None
    return lib


def kernel() -> ctypes.CDLL | None:
    """The kernel library (loaded and built once per process), or None."""
    return build.once(_STATE, _load) if ENABLED else None


def status() -> str:
    """``"on"``, or why torch's step runs instead."""
    return "on" if kernel() is not None else f"off: {_STATE.get('reason', 'turned off')}"


def parts(num_envs: int) -> int:
    """Into how many chunks of environments a pass is cut (:mod:`aeronet.native.parallel`:
    an environment's users and RPs are its own, so any split gives the same bits)."""
    return parallel.parts(num_envs, ENVS_PER_CHUNK)


def ptr(t: torch.Tensor | None) -> int | None:
    """The data pointer of a contiguous CPU tensor (None for None)."""
    return None if t is None else t.data_ptr()


def plain(*tensors: torch.Tensor) -> bool:
    """Whether every tensor is a contiguous CPU tensor without grad (what the passes read);
    floats must be float32."""
    for t in tensors:
        if t.device.type != "cpu" or not t.is_contiguous() or t.requires_grad:
            return False
        if t.is_floating_point() and t.dtype != torch.float32:
            return False
    return True
