"""Build and load the small C kernels of :mod:`aeronet.native` (CPU only, optional).

A kernel is one C file next to this module (with the files it links, :data:`_LINKS`, and the
headers beside them), compiled on first use with the system C compiler
(``$CC``, else ``cc``) into a shared library in the native cache (``$AERONET_NATIVE_DIR``, else
``$XDG_CACHE_HOME/aeronet/native``, else ``~/.cache/aeronet/native``), named by a hash of the
source, the flags, the compiler and torch's version, and loaded with :mod:`ctypes`. Concurrent
builds (the main job's worker processes) are safe: each compiles into its own temporary file and
renames it into place. Nothing here is required: without a compiler, on another platform or
with ``AERONET_NATIVE=0``, :func:`load` returns None and the caller keeps its reference path.
The kernels are built for AVX2 and FMA: callers load them only where :func:`has_avx2` says
torch itself runs AVX2 or AVX-512 kernels (so the CPU has them; a cached library from another
machine is never called on a CPU without them).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

import torch

_HERE = Path(__file__).resolve().parent
#: IEEE double arithmetic in the source's order: no contraction into FMA, no fast-math.
_FLAGS = ("-O2", "-shared", "-fPIC", "-mavx2", "-mfma", "-ffp-contract=off", "-fno-fast-math")
#: Kernels built with more flags: the C solve's elementwise loops vectorise at -O3 (lane-wise
#: IEEE operations: the same bits; GCC reassociates no reduction without -ffast-math).
_EXTRA_FLAGS: dict[str, tuple[str, ...]] = {"exact": ("-O3",)}
_LOADED: dict[str, ctypes.CDLL | None] = {}
#: The OpenMP runtime's entry points, once found (:func:`omp_functions`).
_OMP: dict[str, object] = {}
#: The other C files a kernel's library links (``motion`` calls ``city_slab``'s query).
_LINKS: dict[str, tuple[str, ...]] = {
    "city_slab": ("omp_rows",),
    "motion": ("city_slab", "omp_rows"),
    "alg1_tail": ("torch_replay", "omp_rows"),
    "exact": ("torch_replay", "omp_rows"),
    "rng": ("omp_rows",),
    "rpgm": ("omp_rows",),
}
#: Why the last :func:`load` returned None, per kernel (for :func:`status`).
REASONS: dict[str, str] = {}


def enabled() -> bool:
    """Whether native kernels may be used at all (``AERONET_NATIVE=0`` turns them off)."""
    return os.environ.get("AERONET_NATIVE", "1") != "0"


def cache_dir() -> Path:
    env = os.environ.get("AERONET_NATIVE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "aeronet" / "native"


def has_avx2() -> bool:
    """Whether torch's CPU kernels are AVX2 or AVX-512 ones (the kernels' build target)."""
    return torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512")


def load_for_cpu(name: str, state: dict) -> ctypes.CDLL | None:
    """:func:`load` where the CPU runs the kernels' build target (:func:`has_avx2`), else
    None; why it is None goes to ``state["reason"]``."""
    if not has_avx2():
        capability = torch.backends.cpu.get_cpu_capability()
        state["reason"] = f"torch's CPU kernels are {capability}: no AVX2 here"
        return None
    lib = load(name)
    if lib is None:
        state["reason"] = REASONS.get(name, "not built")
    return lib


def load_checked(
    name: str,
    state: dict,
    declare: Callable[[ctypes.CDLL], None],
    probe: Callable[[ctypes.CDLL], str | None],
) -> ctypes.CDLL | None:
    """:func:`load_for_cpu`, then ``declare(lib)`` (argument types) and ``probe(lib)``: None
    if the kernel computes as its reference does, else why not (then None is returned and the
    reason goes to ``state["reason"]``)."""
    lib = load_for_cpu(name, state)
    if lib is None:
        return None
    declare(lib)
    bad = probe(lib)
    if bad is not None:
        state["reason"] = bad
        return None
    return lib


def once(state: dict, loader: Callable[[], ctypes.CDLL | None]) -> ctypes.CDLL | None:
    """``loader()``'s library, kept in ``state["lib"]`` (one load and check per process), or
    None with ``state["reason"]``; None without calling it when turned off."""
    if "lib" not in state:
        if enabled():
            state["lib"] = loader()
        else:
            state["lib"], state["reason"] = None, "turned off (AERONET_NATIVE=0)"
    return state["lib"]


def _compiler() -> str | None:
    cc = os.environ.get("CC", "cc")
    return shutil.which(cc)


def load(name: str) -> ctypes.CDLL | None:
    """The compiled kernel ``<name>.c`` (built on first use, cached), or None with the reason
    in :data:`REASONS` (not x86-64 Linux, no compiler, the build failed, turned off)."""
    if name in _LOADED:
        return _LOADED[name]
    lib = None
    if not enabled():
        REASONS[name] = "turned off (AERONET_NATIVE=0)"
    elif platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        REASONS[name] = f"no native kernels on {platform.system()} {platform.machine()}"
    elif (cc := _compiler()) is None:
        REASONS[name] = "no C compiler ($CC or cc) on the PATH"
    else:
        lib = _build_and_load(name, cc)
    _LOADED[name] = lib
    return lib


def _build_and_load(name: str, cc: str) -> ctypes.CDLL | None:
    files = [_HERE / f"{part}.c" for part in (name, *_LINKS.get(name, ()))]
    # the headers count too: a kernel compiled against an older one must not be reused
    sources = [f.read_bytes() for f in (*files, *sorted(_HERE.glob("*.h")))]
    flags = (*_FLAGS, *_EXTRA_FLAGS.get(name, ()))
    tag = hashlib.sha256(
        b"\0".join([*sources, " ".join(flags).encode(), cc.encode(), torch.__version__.encode()])
    ).hexdigest()[:16]
    target = cache_dir() / f"{name}-{tag}.so"
    if not target.exists():
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
            os.close(fd)
            cmd = [cc, *flags, "-o", tmp, *map(str, files), "-lm"]
            try:
                done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
                if done.returncode != 0:
                    REASONS[name] = f"the build failed: {done.stderr.strip()[:400]}"
                    return None
                os.replace(tmp, target)  # atomic: a concurrent build renames the same bytes
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        except (OSError, subprocess.SubprocessError) as exc:
            REASONS[name] = f"the build failed: {exc}"
            return None
    try:
        lib = ctypes.CDLL(str(target))
    except OSError as exc:
        REASONS[name] = f"could not load {target}: {exc}"
        return None
    if "omp_rows" in _LINKS.get(name, ()):
        lib.aeronet_set_omp.argtypes = [ctypes.c_void_p] * 3
        lib.aeronet_set_omp.restype = None
        lib.aeronet_set_omp(*omp_functions())
    return lib


def omp_functions() -> tuple[int | None, int | None, int | None]:
    """The addresses of ``GOMP_parallel``, ``omp_get_thread_num`` and ``omp_get_num_threads``
    in the OpenMP runtime torch loaded (its own ``libgomp``, or a runtime that exports the GNU
    entry points), or Nones: then ``omp_rows.c`` runs every call in one piece."""
    if "functions" not in _OMP:
        found: tuple[int | None, int | None, int | None] = (None, None, None)
        try:
            with open("/proc/self/maps") as maps:
                paths = {line.split()[-1] for line in maps if "omp" in line.rsplit("/", 1)[-1]}
        except OSError:
            paths = set()
        # torch's own copy first: another library's libgomp in the process is another team
        torch_lib = str(Path(torch.__file__).resolve().parent)
        runtimes = [p for p in paths if "gomp" in p or "iomp5" in p]
        _OMP["path"] = None
        for path in sorted(runtimes, key=lambda p: (not p.startswith(torch_lib), p)):
            try:
                rt = ctypes.CDLL(path)  # already loaded by torch: the same handle
                names = ("GOMP_parallel", "omp_get_thread_num", "omp_get_num_threads")
                found = tuple(ctypes.cast(getattr(rt, n), ctypes.c_void_p).value for n in names)  # type: ignore[assignment]
                _OMP["path"] = path
                break
            except (OSError, AttributeError):
                continue
        _OMP["functions"] = found
    return _OMP["functions"]  # type: ignore[return-value]


def torch_symbol(symbol: str) -> int | None:
    """The address of an exported function of torch's CPU library (its Sleef kernels), or
    None."""
    path = Path(torch.__file__).resolve().parent / "lib" / "libtorch_cpu.so"
    try:
        lib = ctypes.CDLL(str(path))  # already loaded by torch: the same handle
        return ctypes.cast(getattr(lib, symbol), ctypes.c_void_p).value
    except (OSError, AttributeError):
        return None
