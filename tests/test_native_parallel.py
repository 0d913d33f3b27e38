"""Row-parallel C kernel calls (:mod:`aeronet.native.parallel`, ``omp_rows.c``): chunks of rows
run side by side in torch's OpenMP team and give the same bits as one call over all rows."""

from __future__ import annotations

import ctypes
import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from aeronet.allocation import common
from aeronet.allocation import exact as ex
from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
from aeronet.interfaces import Budget
from aeronet.native import build, parallel
from aeronet.native import city as native_city
from aeronet.native import exact as native_exact
from aeronet.native import motion as native_motion
from aeronet.native import rng as native_rng
from aeronet.native import rpgm as native_rpgm
from tests.test_allocation_tail import problems, require_native
from tests.test_native_exact import reference, same_bits


def test_parts_follow_the_thread_count_and_the_least_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    assert parallel.parts(10, 4, threads=2) == 2
    assert parallel.parts(7, 4, threads=2) == 1  # two chunks would be under 4 rows
    assert parallel.parts(100, 1, threads=3) == 3
    assert parallel.parts(0, 1, threads=4) == 1
    assert parallel.parts(5, 0, threads=8) == 5
    monkeypatch.setattr(parallel, "THREADS", None)
    assert parallel.parts(10**6, 1) == torch.get_num_threads()
    monkeypatch.setattr(parallel, "THREADS", 3)
    assert parallel.parts(10**6, 1) == 3


def slab_lib() -> ctypes.CDLL:
    lib = native_city.kernel()
    require_native(lib is not None, native_city.status(), "the C slab query")
    return lib  # type: ignore[return-value]


def test_the_chunks_run_in_torchs_openmp_team() -> None:
    """Where torch runs on OpenMP (its CPU wheels bundle libgomp) the kernels find the
    runtime, and three chunks run on three team threads; one chunk runs in the caller."""
    lib = slab_lib()
    if None in build.omp_functions():
        assert "OpenMP" not in torch.__config__.parallel_info(), "the runtime was not found"
        pytest.skip("torch does not run on an OpenMP runtime here")
    bundled = Path(torch.__file__).resolve().parent / "lib" / "libgomp.so.1"
    if bundled.exists():  # torch's own team, not another library's copy of the runtime
        assert build._OMP["path"] == str(bundled)
    lib.aeronet_rows_who.argtypes = [ctypes.c_int64, ctypes.c_void_p]
    who = np.full(3, -1, dtype=np.int64)
    lib.aeronet_rows_who(3, who.ctypes.data)
    assert sorted(who.tolist()) == [0, 1, 2]
    one = np.full(1, -1, dtype=np.int64)
    lib.aeronet_rows_who(1, one.ctypes.data)
    assert one.tolist() == [0]


def test_the_status_says_how_the_kernels_run(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(parallel, "THREADS", 1)
    assert parallel.status().startswith("whole")
    monkeypatch.setattr(parallel, "THREADS", 3)
    if None not in build.omp_functions():  # torch's runtime here (see the test above)
        assert parallel.status() == "split: up to 3 chunks in torch's OpenMP team"
    monkeypatch.setattr(build, "_OMP", {"functions": (None, None, None)})
    assert "not found" in parallel.status()


def whole_and_split(call, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """``call()`` with every kernel call in one piece, and cut into 3 (uneven) chunks."""
    for module, name in ((native_city, "PAIRS_PER_CHUNK"), (native_exact, "CELLS_PER_CHUNK"),
                         (native_rng, "DRAWS_PER_CHUNK"), (native_rpgm, "ENVS_PER_CHUNK")):  # fmt: skip
        monkeypatch.setattr(module, name, 1)
    monkeypatch.setattr(parallel, "THREADS", 1)
    whole = call()
    monkeypatch.setattr(parallel, "THREADS", 3)
    return whole, call()


def test_the_los_of_split_calls_is_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    slab_lib()
    sim = Simulator(load_scenario("scenarios/paper.yaml"), num_envs=8)
    g = torch.Generator().manual_seed(3)
    e, u, k = 41, 5, 22  # 4,510 links: the C path (geometry._INDEX_MIN_LINKS)
    w = torch.cat([torch.rand(e, k, 2, generator=g) * 1000, torch.full((e, k, 1), 1.5)], -1)
    q = torch.cat([torch.rand(e, u, 2, generator=g) * 1000, torch.full((e, u, 1), 60.0)], -1)
    calls = {"n": 0}
    real = native_city.blocked_pairs

    def spy(*args):  # type: ignore[no-untyped-def]
        out = real(*args)
        calls["n"] += out is not None
        return out

    monkeypatch.setattr(native_city, "blocked_pairs", spy)
    whole, split = whole_and_split(lambda: sim.city.links_blocked(w, q), monkeypatch)
    assert calls["n"] == 2  # the C query answered both
    assert 0.02 < whole.float().mean() < 0.5  # both answers occur
    assert torch.equal(whole, split)


def test_the_exact_solve_of_split_calls_is_torchs(monkeypatch: pytest.MonkeyPatch) -> None:
    lib = native_exact.kernel()
    require_native(lib is not None, native_exact.status(), "the C exact solve")
    a, act = problems(101, 22, 4)
    prob = common.normalize(a, act, Budget(20e6, 2.0, 1e6, 23e6))
    whole, split = whole_and_split(
        lambda: list(native_exact.solve(prob, 8, 10, ex._LN_H3)), monkeypatch
    )
    same_bits(whole, reference(prob))
    same_bits(split, whole)


@pytest.mark.parametrize("draw", ["bits", "uniform32", "uniform64", "fields24"])
def test_the_draws_of_split_calls_are_the_same(draw: str, monkeypatch: pytest.MonkeyPatch) -> None:
    require_native(native_rng.kernel() is not None, native_rng.status(), "the C RNG")
    g = torch.Generator().manual_seed(5)
    key = torch.randint(0, 2**62, (29,), generator=g, dtype=torch.int64)
    counter = torch.randint(0, 2**20, (29,), generator=g, dtype=torch.int64)
    calls = {
        "bits": lambda: [native_rng.bits(key, counter, 77, 13)],
        "uniform32": lambda: [native_rng.uniform(key, counter, 77, 13, torch.float32)],
        "uniform64": lambda: [native_rng.uniform(key, counter, 77, 13, torch.float64)],
        "fields24": lambda: list(native_rng.fields24(key, counter, 77, 13)),  # type: ignore[arg-type]
    }
    whole, split = whole_and_split(calls[draw], monkeypatch)
    for w, s in zip(whole, split):
        assert torch.equal(w, s)


def test_a_forked_child_runs_the_kernels_whole(monkeypatch: pytest.MonkeyPatch) -> None:
    """libgomp's team does not survive a fork: a child runs every call in one piece (and
    finishes) after the parent split calls."""
    lib = native_exact.kernel()
    require_native(lib is not None, native_exact.status(), "the C exact solve")
    monkeypatch.setattr(native_exact, "CELLS_PER_CHUNK", 1)
    monkeypatch.setattr(parallel, "THREADS", 2)
    a, act = problems(64, 22, 6)
    prob = common.normalize(a, act, Budget(20e6, 2.0, 1e6, 30e6))
    want = native_exact.solve(prob, 8, 10, ex._LN_H3)  # a parallel region in the parent
    pid = os.fork()
    if pid == 0:  # the child: exit 0 with the same bits, 1 otherwise
        ok = parallel.parts(64, 1) == 1
        got = native_exact.solve(prob, 8, 10, ex._LN_H3)
        os._exit(0 if ok and all(torch.equal(g, w) for g, w in zip(got, want)) else 1)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            assert os.waitstatus_to_exitcode(status) == 0
            return
        time.sleep(0.05)
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    pytest.fail("the forked child hung")


def test_simulator_slots_are_the_same_split(monkeypatch: pytest.MonkeyPatch) -> None:
    """Whole slots (the motion rule's first tries and retries, the RPGM passes, the LoS, the
    draws, the exact solve) with every split kernel in one piece and in 3 chunks."""
    lib = native_motion.kernel()
    require_native(lib is not None, native_motion.status(), "the C motion rule")
    monkeypatch.setattr(native_motion, "MOVERS_PER_CHUNK", 1)
    monkeypatch.setattr(native_motion, "RETRIES_PER_CHUNK", 1)
    retried = {"rows": 0}
    real_retry = lib.aeronet_move_retry  # type: ignore[union-attr]

    def retry(parts, world, m, *rest):  # type: ignore[no-untyped-def]
        retried["rows"] = max(retried["rows"], m)
        return real_retry(parts, world, m, *rest)

    monkeypatch.setattr(lib, "aeronet_move_retry", retry)
    sc = load_scenario("scenarios/paper.yaml", ["allocation.allocator.name=exact"])

    def run() -> list[torch.Tensor]:
        sim = Simulator(sc, num_envs=24)
        sim.reset()
        g = torch.Generator().manual_seed(8)
        out = []
        for _ in range(6):
            step = (torch.rand(24, sim.num_uavs, 2, generator=g) * 2 - 1) * sim.step_max_m
            sim.step(step.to(sim.dtype))
            out += [sim.mob.user_xy_m.clone(), sim.uav_xy_m.clone(), sim.observations().clone()]
        return out

    whole, split = whole_and_split(run, monkeypatch)
    assert retried["rows"] >= 2  # the retries were cut into chunks too
    for w, s in zip(whole, split):
        assert torch.equal(w, s)
