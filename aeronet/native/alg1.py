"""Algorithm 1's two overhead-bound loops in C (``alg1_tail.c``): the numpy loops' bits,
without their per-call overhead.

- **The transfer tail** (``qos_heuristic._transfer_tail``). The bandwidth loop hands its last
  rows (a few to a few dozen per call at the main job's config) to a loop of up to ``I_max``
  transfers; in numpy each transfer costs ~15 calls of a few microseconds whatever the row
  count. The C loop runs each row to its end (it fits, settles into a 2-cycle, or reaches
  ``I_max``) in microseconds. Its ``exp2`` is torch's own vector kernel (Sleef's
  ``exp2d4_u10``, from torch's library), its row sum replays the 4-lane order of torch's
  AVX2 sum kernel.
- **The slack passes** (``qos_heuristic._slack_passes_numpy``): every busy row's passes in
  lockstep, as numpy runs them, with one ``log2`` and one ``expm1`` call per pass.
  ``torch.log2`` is *not* Sleef's exported ``log2d4_u10`` on torch's CPU wheels (42 of 8,208
  probes near 1 differ, measured; by all signs MKL's, which torch does not export), and no
  other exported kernel was found to match, so the C loop calls back into torch for both, on
  a buffer it shares with Python.

Both are used only where they reproduce the numpy loops bit for bit. The slack passes need
IEEE doubles and torch's own calls, so they run in C on any x86-64 CPU with AVX2 where the
kernel builds (:func:`kernel`). The tail's ``exp2`` and row sum are torch's AVX2 kernels
replayed, so it runs in C only where torch's CPU kernels are the AVX2 ones and the kernel's
``exp2`` and row sums equal torch's on a probe set, checked on first use (:func:`tail_kernel`;
AVX-512 machines keep the numpy tail for now). Otherwise, or without a C compiler, the numpy
loops run, with the same results; the tests compare both loops on the look-ahead's own inputs.
``AERONET_NATIVE=0`` turns both off; :func:`status` says what runs.
"""

from __future__ import annotations

import ctypes
import threading

import numpy as np
import torch

from aeronet.allocation.common import LN2, TINY, Problem
from aeronet.native import build, parallel

_KERNEL = "alg1_tail"
_STATE: dict[str, object] = {}
#: Fewest rows a thread's share of a transfer tail gets (a row runs ~5-7 us here).
TAIL_ROWS_PER_CHUNK = 16

_f64p = ctypes.POINTER(ctypes.c_double)
_i64p = ctypes.POINTER(ctypes.c_int64)
#: ``void (*)(int which, int64_t n)``: the C passes' call back into torch (log2, expm1).
_TORCH_FN = ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.c_int64)


class _TorchCall:
    """The slack passes' log2 / expm1, torch's own kernels (``torch.log2`` is not the exported
    Sleef kernel on torch's CPU wheels: see the module docstring) applied in place to a buffer
    shared with the C loop. A Python exception cannot cross the C frames: it is kept and raised
    after the call returns."""

    def __init__(self) -> None:
        self.buf = np.zeros(0)
        self.error: BaseException | None = None
        self.c_fn = _TORCH_FN(self._call)  # kept alive as long as this object

    def buffer(self, n: int) -> np.ndarray:
        if self.buf.size < n:
            self.buf = np.zeros(max(n, 2 * self.buf.size))
        return self.buf

    def _call(self, which: int, n: int) -> None:
        try:
            # A view made now, not kept: one made under torch.inference_mode() (a rollout's)
            # is an inference tensor, which may not be written outside it.
            x = torch.from_numpy(self.buf[:n])
            (torch.log2 if which == 0 else torch.expm1)(x, out=x)
        except BaseException as exc:  # raised by slack_passes once C returns
            self.error = exc


#: One call-back buffer per thread (ctypes releases the GIL while C runs, so two threads'
#: passes could otherwise share it).
_CALLS = threading.local()


def _ptr(a: np.ndarray) -> ctypes._Pointer:
    return a.ctypes.data_as(_f64p)


def _declare(lib: ctypes.CDLL) -> None:
    i64, f64 = ctypes.c_int64, ctypes.c_double
    lib.aeronet_set_exp2.argtypes = [ctypes.c_void_p]
    lib.aeronet_set_exp2.restype = None
    lib.aeronet_row_sums.argtypes = [i64, i64, _f64p, _f64p]
    lib.aeronet_row_sums.restype = None
    lib.aeronet_exp2.argtypes = [i64, _f64p, _f64p]
    lib.aeronet_exp2.restype = None
    lib.aeronet_transfer_tail.argtypes = [i64, i64, i64, *([_f64p] * 5), f64, i64, _i64p]
    lib.aeronet_transfer_tail.restype = ctypes.c_int
    lib.aeronet_slack_passes.argtypes = [
        i64, i64, *([_f64p] * 7), f64, f64, f64, f64, ctypes.c_int, i64, f64, f64,
        ctypes.POINTER(ctypes.c_uint8), _i64p, _f64p, _TORCH_FN,
    ]  # fmt: skip
    lib.aeronet_slack_passes.restype = ctypes.c_int


def _probe_mismatch(lib: ctypes.CDLL) -> str | None:
    """What differs between the kernel's primitives and torch's on a probe set, or None."""
    g = np.random.default_rng(20261222)
    # exp2 over the tail's range: rates per bandwidth share from ~0 to past overflow.
    x = np.concatenate(
        [
            g.uniform(-2.0, 2.0, 4096),
            g.uniform(0.0, 1100.0, 4096),
            10.0 ** g.uniform(-12, 3, 4096),
            [0.0, 1e-300, 1023.999, 1024.0, 1100.0, np.inf],
        ]
    )
    x = np.concatenate([x, np.zeros(-x.size % 16)])  # whole blocks: torch's vector path
    want = torch.exp2(torch.from_numpy(x)).numpy()
    got = np.empty_like(x)
    lib.aeronet_exp2(x.size, _ptr(x), _ptr(got))
    if not np.array_equal(got, want):
        return f"exp2 differs from torch's on {int((got != want).sum())} of {x.size} probes"
    for n in [*range(1, 80), 128, 200, 255, 256, 257, 1000, 4099]:
        rows = g.uniform(0.0, 1.0, (37, n)) * 10.0 ** g.uniform(-6, 2, (37, 1))
        want = torch.sum(torch.from_numpy(rows), 1).numpy()
        got = np.empty(rows.shape[0])
        lib.aeronet_row_sums(rows.shape[0], n, _ptr(rows), _ptr(got))
        if not np.array_equal(got, want):
            return f"the row sum of {n} entries differs from torch's"
    return None


def _load() -> ctypes.CDLL | None:
    """The library for both loops, or None; whether the tail's primitives hold is set apart
    (``_STATE["tail"]``): the slack passes need only IEEE doubles and torch's call back."""
    _STATE["tail"] = False
    lib = build.load_for_cpu(_KERNEL, _STATE)
    if lib is None:
        return None
    _declare(lib)
    capability = torch.backends.cpu.get_cpu_capability()
    exp2 = build.torch_symbol("Sleef_exp2d4_u10")
    if capability != "AVX2":
        # AVX-512 kernels sum in 8 lanes and call exp2d8: another order (not replayed here).
        _STATE["tail_reason"] = f"torch's CPU kernels are {capability}, the C tail replays AVX2's"
    elif exp2 is None:
        _STATE["tail_reason"] = "torch's library exports no Sleef_exp2d4_u10"
    else:
        lib.aeronet_set_exp2(exp2)
        bad = _probe_mismatch(lib)
        _STATE["tail"] = bad is None
        _STATE["tail_reason"] = bad or ""
    return lib


def kernel() -> ctypes.CDLL | None:
    """The kernel library (built and loaded once per process): the slack passes run in C
    when this is not None."""
    return build.once(_STATE, _load)


def tail_kernel() -> ctypes.CDLL | None:
    """The library when the transfer tail may run in C too (torch's AVX2 kernels, whose
    ``exp2`` and row sums the kernel matched on the probe set), else None."""
    lib = kernel()
    return lib if lib is not None and _STATE.get("tail") else None


def status() -> str:
    """``"on"`` (both loops in C), or what runs in numpy and why."""
    if kernel() is None:
        return f"off: {_STATE.get('reason', 'unknown')}"
    if tail_kernel() is None:
        return f"slack passes on, transfer tail off: {_STATE.get('tail_reason', 'unknown')}"
    return "on"


def transfer_tail(
    br: torch.Tensor,
    rl: torch.Tensor,
    inv_a: torch.Tensor,
    inact: torch.Tensor,
    pen: torch.Tensor,
    db: float,
    iters: int,
    stats: dict[str, int] | None = None,
) -> torch.Tensor:
    """``qos_heuristic._transfer_tail`` in C: the same ``(M, K)`` float64 CPU bandwidths and
    ``stats`` (``iterations``, ``frozen``). Call only when :func:`tail_kernel` is not None."""
    lib = tail_kernel()
    assert lib is not None, "the C tail is not available (see aeronet.native.alg1.status())"
    m, k = br.shape
    out = np.array(br.numpy(), dtype=np.float64, order="C", copy=True)
    args = [np.ascontiguousarray(t.numpy(), dtype=np.float64) for t in (rl, inv_a, inact, pen)]
    st = np.zeros(2, dtype=np.int64)
    # rows in chunks side by side in torch's threads (aeronet.native.parallel)
    rc = lib.aeronet_transfer_tail(
        parallel.parts(m, TAIL_ROWS_PER_CHUNK), m, k, _ptr(out), *(_ptr(a) for a in args),
        float(db), int(iters), st.ctypes.data_as(_i64p),
    )  # fmt: skip
    if rc != 0:
        raise MemoryError(f"the C transfer tail could not allocate {5 * k} doubles")
    if stats is not None:
        stats["iterations"], stats["frozen"] = int(st[0]), int(st[1])
    return torch.from_numpy(out)


def slack_passes(
    sr: np.ndarray,
    br: np.ndarray,
    ar: np.ndarray,
    chi: np.ndarray,
    p_min: np.ndarray,
    p_sum: np.ndarray,
    rh_sum: np.ndarray,
    prob: Problem,
    ds: float,
    kind: str,
    max_passes: int,
    stats: dict[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``qos_heuristic._slack_passes_numpy`` in C: the same slack rows ``(M, K)``, ``stuck
    (M,)`` and ``stats`` (``passes``, ``row_passes``), its log2 and expm1 torch's through a
    call back. Call only when :func:`kernel` is not None, with ``M >= 1``."""
    lib = kernel()
    assert lib is not None, "the C passes are not available (see aeronet.native.alg1.status())"
    call = getattr(_CALLS, "call", None)
    if call is None:
        call = _CALLS.call = _TorchCall()
    m, k = sr.shape
    out = np.array(sr, dtype=np.float64, order="C", copy=True)
    chi_w = np.array(chi, dtype=np.float64, order="C", copy=True)
    p_min_w = np.array(p_min, dtype=np.float64, order="C", copy=True)
    br_c, ar_c = (np.ascontiguousarray(x, dtype=np.float64) for x in (br, ar))
    sums = [np.ascontiguousarray(x.reshape(-1), dtype=np.float64) for x in (p_sum, rh_sum)]
    stuck = np.zeros(m, dtype=np.uint8)
    st = np.zeros(2, dtype=np.int64)
    buf = call.buffer(2 * m)
    call.error = None
    rc = lib.aeronet_slack_passes(
        m, k, _ptr(out), _ptr(br_c), _ptr(ar_c), _ptr(chi_w), _ptr(p_min_w),
        _ptr(sums[0]), _ptr(sums[1]), float(prob.slack_max), float(prob.rate_min),
        float(prob.cap), float(ds), int(kind == "fronthaul"), int(max_passes), LN2, TINY,
        stuck.ctypes.data_as(ctypes.POINTER(ctypes.c_uint8)), st.ctypes.data_as(_i64p),
        _ptr(buf), call.c_fn,
    )  # fmt: skip
    if call.error is not None:
        raise RuntimeError("torch's log2 / expm1 failed inside the C slack passes") from call.error
    if rc != 0:
        raise MemoryError(f"the C slack passes could not allocate scratch for {m} rows")
    if stats is not None:
        stats["passes"], stats["row_passes"] = int(st[0]), int(st[1])
    return out, stuck.astype(bool)
