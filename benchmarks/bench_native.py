"""The C loops (``aeronet.native``) against numpy's and torch's, side by side in one run.

1. **Per call**: the ``exact`` allocator's solve on the cells of ``bench_env.py``'s eq. (13)
   slots (E = 256, K = 22, UAVs flying random steps, mean and instantaneous CSI), torch's and
   C's on the same inputs (min of 3), checked equal bit for bit; the transfer tails and slack passes that the look-ahead of ``paper.yaml``
   hands over (E = 128, K = 22 and 50, UAVs flying random half steps), each timed with numpy
   and with C on the same inputs (min of 3), and checked equal bit for bit; and the look-ahead's
   LoS query (every user to every candidate UAV position) with torch's query and with C's.
2. **The world step** (``bench_world.py``'s: mobility, LoS, channel; E = 1024 on
   ``--world-threads`` threads) with the world's C loops (the city query, the motion rule, the
   RPGM passes, the RNG's draws) off and on, interleaved in blocks of slots; the world states
   checked equal after each pair of blocks. Then, on the same threads, the row-parallel C
   kernels (``aeronet.native.parallel``) whole and split across torch's threads: the world
   step and the look-ahead env step of ``paper.yaml`` at E = 128 (``qos_heuristic`` and
   ``exact``), interleaved, the states and observations checked equal.
3. **Training**: the scenario's policy for ``--iterations``, alternating for ``--rounds``
   rounds in this process (the machine's speed drifts: compare within a round) with no C loop,
   with Algorithm 1's and with all of them; collection and update seconds from the training
   curve, end-to-end env-steps/s; then a check that every run trained the same weights, bit
   for bit.

    python benchmarks/bench_native.py [--iterations 12] [--rounds 2] [--threads 1]
        [--world-threads 2] [--skip-training] [--set key=value ...]

Nothing else may run beside it.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import aeronet.allocation.qos_heuristic as qh
from aeronet.allocation import common
from aeronet.allocation import exact as ex
from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
from aeronet.native import alg1, parallel
from aeronet.native import city as native_city
from aeronet.native import exact as native_exact
from aeronet.native import motion as native_motion
from aeronet.native import rng as native_rng
from aeronet.native import rpgm as native_rpgm
from aeronet.train import train_policy

ROOT = Path(__file__).resolve().parents[1]


def captured_inputs(k: int, e: int = 128, slots: int = 30) -> tuple[list, list]:
    """The (tail, passes) argument tuples of ``slots`` look-ahead maps at K users."""
    tails, passes = [], []
    tail_fn, pass_fn = qh._transfer_tail, qh._slack_passes_numpy

    def spy_tail(*args):  # type: ignore[no-untyped-def]
        tails.append(tuple(a.clone() if isinstance(a, torch.Tensor) else a for a in args))
        return tail_fn(*args)

    def spy_passes(*args):  # type: ignore[no-untyped-def]
        passes.append(copy.deepcopy(args))
        return pass_fn(*args)

    sim = Simulator(load_scenario(ROOT / "scenarios" / "paper.yaml", [f"users.num_users={k}"]), e)
    sim.reset()
    gen = torch.Generator().manual_seed(0)
    qh._NATIVE, qh._transfer_tail, qh._slack_passes_numpy = False, spy_tail, spy_passes
    try:
        for _ in range(slots):
            step = (torch.rand(e, sim.num_uavs, 2, generator=gen) * 2 - 1) * (0.5 * sim.step_max_m)
            sim.step(step.to(sim.dtype))
            sim.observer.lookahead.scores()
    finally:
        qh._NATIVE, qh._transfer_tail, qh._slack_passes_numpy = True, tail_fn, pass_fn
    return tails, passes


def exact_inputs(csi: str, e: int = 256, slots: int = 40) -> list[common.Problem]:
    """The normalised problems ``exact`` gets in ``slots`` slots of ``bench_env.py``'s eq. (13)
    setting (UAVs flying full random steps)."""
    probs = []
    real = ex.ExactAllocator.allocate

    def spy(self, gain, active, budget):  # type: ignore[no-untyped-def]
        probs.append(common.normalize(gain, active, budget))
        return real(self, gain, active, budget)

    overrides = [
        "allocation.allocator.name=exact", f"channel.csi={csi}",
        "observation.lookahead.enabled=false", "action.mode=displacement",
    ]  # fmt: skip
    sim = Simulator(load_scenario(ROOT / "scenarios" / "paper.yaml", overrides), e)
    gen = torch.Generator().manual_seed(0)
    ex.ExactAllocator.allocate = spy  # type: ignore[method-assign]
    try:
        for _ in range(slots):
            sim.step((torch.rand(e, sim.num_uavs, 2, generator=gen) * 2 - 1) * sim.step_max_m)
    finally:
        ex.ExactAllocator.allocate = real  # type: ignore[method-assign]
    return probs


def exact_per_call() -> None:
    print(
        "exact's solve per call, bench_env.py's eq. (13) cells (E = 256, 40 slots), ms (min of 3):"
    )
    print(f"{'csi':<14} {'QoS met / slack / infeasible':>28} {'torch':>8} {'C':>8} {'speed-up':>8}")
    for csi in ("mean", "instantaneous"):
        probs = exact_inputs(csi)
        t_ref = t_c = 0.0
        levels = torch.zeros(3, dtype=torch.int64)
        for prob in probs:
            a, sol = best_of(ex.solve, (prob,))
            b, got = best_of(native_exact.solve, (prob, 8, 10, ex._LN_H3))
            t_ref, t_c = t_ref + a, t_c + b
            u = sol.s.unsort
            want = [u(sol.b), u(sol.p), u(sol.slack), u(sol.rate), u(sol.targets), sol.level]
            assert all(torch.equal(x, y) for x, y in zip(want, got)), "the C solve differs"
            levels += torch.bincount(sol.level, minlength=3)
        share = " / ".join(f"{x / levels.sum() * 100:.0f} %" for x in levels.tolist())
        n = len(probs)
        print(
            f"{csi:<14} {share:>28} {t_ref / n * 1e3:>8.2f} {t_c / n * 1e3:>8.2f} "
            f"{t_ref / max(t_c, 1e-12):>7.1f}x"
        )
    print("(every call: the same bits)")


def best_of(fn, args, n: int = 3) -> tuple[float, object]:  # type: ignore[no-untyped-def]
    best, out = float("inf"), None
    for _ in range(n):
        fresh = copy.deepcopy(args)
        t0 = time.perf_counter()
        out = fn(*fresh)
        best = min(best, time.perf_counter() - t0)
    return best, out


def per_call() -> None:
    print("per call, look-ahead inputs (E = 128, 30 slots), ms per call (min of 3):")
    print(
        f"{'K':>4} {'loop':<13} {'calls':>5} {'rows/call':>9} {'numpy':>8} {'C':>8} {'speed-up':>8}"
    )
    for k in (22, 50):
        tails, passes = captured_inputs(k)
        for name, calls, ref, native in (
            ("transfer tail", tails, qh._transfer_tail, alg1.transfer_tail),
            ("slack passes", passes, qh._slack_passes_numpy, alg1.slack_passes),
        ):
            t_ref = t_c = 0.0
            for args in calls:
                a, want = best_of(ref, args)
                b, got = best_of(native, args)
                t_ref, t_c = t_ref + a, t_c + b
                same = (
                    torch.equal(want, got)
                    if isinstance(want, torch.Tensor)
                    else all(np.array_equal(x, y) for x, y in zip(want, got))
                )
                assert same, f"{name} at K = {k}: the C loop differs from numpy's"
            n = max(1, len(calls))
            rows = sum(c[0].shape[0] for c in calls) / n
            print(
                f"{k:>4} {name:<13} {len(calls):>5} {rows:>9.1f} {t_ref / n * 1e3:>8.3f} "
                f"{t_c / n * 1e3:>8.3f} {t_ref / max(t_c, 1e-12):>7.1f}x"
            )
    print("(every call: the same bits)")
    sc = load_scenario(ROOT / "scenarios" / "paper.yaml")
    sim = Simulator(sc, 128)
    sim.reset()
    offsets = sim.observer.lookahead.offsets
    moved = (sim.uav_xy_m[:, :, None, :] + offsets[None, None]).reshape(128, -1, 2)
    uav = torch.cat([moved, torch.full_like(moved[..., :1], sc.uav.altitude_m)], -1)
    user = sim.mob.user_xy_m
    user = torch.cat([user, torch.full_like(user[..., :1], sc.users.height_m)], -1)
    times, answers = {}, {}
    for enabled in (False, True, False, True):
        native_city.ENABLED = enabled
        best = float("inf")
        for _ in range(10):
            t0 = time.perf_counter()
            answers[enabled] = sim.city.links_blocked(user, uav)
            best = min(best, time.perf_counter() - t0)
        times[enabled] = min(times.get(enabled, best), best)
    native_city.ENABLED = True
    assert torch.equal(answers[False], answers[True]), "the C city query differs from torch's"
    n = user.shape[0] * user.shape[1] * uav.shape[1]
    print(
        f"look-ahead LoS, {n:,} links: torch {times[False] * 1e3:.2f} ms, C "
        f"{times[True] * 1e3:.2f} ms, {times[False] / times[True]:.1f}x (the same answers)"
    )


def world_loops(on: bool) -> None:
    """The world step's C loops on or off (Algorithm 1's are :data:`qh._NATIVE`)."""
    for mod in (native_city, native_motion, native_rpgm, native_rng):
        mod.ENABLED = on


def world_step_rates(threads: int, e: int = 1024, rounds: int = 6, slots: int = 100) -> None:
    """World-steps/s with the world's C loops off and on, interleaved, the states compared."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_world import displacements, world_step

    torch.set_num_threads(threads)
    sc = load_scenario(ROOT / "scenarios" / "paper.yaml", ["allocation.allocator.name=equal"])
    sims = {on: Simulator(sc, num_envs=e) for on in (False, True)}
    disp = displacements(e, sims[True].num_uavs, sims[True].step_max_m)
    rates: dict[bool, list[float]] = {False: [], True: []}
    for r in range(rounds + 1):
        for on, sim in sims.items():
            world_loops(on)
            t0 = time.perf_counter()
            for i in range(slots):
                world_step(sim, disp[(r * slots + i) % len(disp)])
            if r:  # the first round warms up (indices built, caches filled)
                rates[on].append(slots * e / (time.perf_counter() - t0))
        world_loops(True)
        a, b = sims[False], sims[True]
        same = torch.equal(a.mob.user_xy_m, b.mob.user_xy_m) and torch.equal(a.uav_xy_m, b.uav_xy_m)
        if not same:
            raise SystemExit("the world's C loops changed the world state")
    off, on = (float(np.median(rates[x])) for x in (False, True))
    print(
        f"\nworld step, E = {e}, {threads} thread(s), median of {rounds} blocks of {slots} "
        f"slots: torch / numpy {off:,.0f} world-steps/s, C {on:,.0f}, {on / off:.2f}x "
        "(the same world states)"
    )
    torch.set_num_threads(1)


def split_rates(threads: int, rounds: int = 6) -> None:
    """The row-parallel kernels (:mod:`aeronet.native.parallel`) whole and split across
    torch's threads, interleaved, the states compared: the world step at E = 1024 and the
    look-ahead env step (``paper.yaml``: step + observations) at the main job's E = 128."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_world import displacements, world_step

    torch.set_num_threads(threads)
    paper = ROOT / "scenarios" / "paper.yaml"
    print(f"\nthe C kernels whole / split into {threads} chunks ({threads} torch threads), "
          f"median of {rounds} interleaved blocks:")  # fmt: skip
    cases = [("world step, E = 1024", ["allocation.allocator.name=equal"], 1024, 60, False)]
    for name in ("qos_heuristic", "exact"):
        over = [f"allocation.allocator.name={name}"]
        cases.append((f"look-ahead env step, {name}, E = 128", over, 128, 30, True))
    for label, over, e, slots, env in cases:
        sc = load_scenario(paper, over)
        sims = {split: Simulator(sc, num_envs=e) for split in (False, True)}
        g = torch.Generator().manual_seed(0)
        disp = displacements(e, sims[True].num_uavs, sims[True].step_max_m)
        moves = [(torch.rand(e, sims[True].num_uavs, 2, generator=g) * 2 - 1) for _ in range(8)]
        rates: dict[bool, list[float]] = {False: [], True: []}
        obs: dict[bool, torch.Tensor] = {}
        for r in range(rounds + 1):
            for split, sim in sims.items():
                parallel.THREADS = None if split else 1
                t0 = time.perf_counter()
                for i in range(slots):
                    if env:
                        sim.step((moves[i % 8] * 0.5 * sim.step_max_m).to(sim.dtype))
                        obs[split] = sim.observations()
                    else:
                        world_step(sim, disp[(r * slots + i) % len(disp)])
                if r:  # the first round warms up
                    rates[split].append(slots * e / (time.perf_counter() - t0))
            a, b = sims[False], sims[True]
            same = torch.equal(a.mob.user_xy_m, b.mob.user_xy_m)
            same = same and torch.equal(a.uav_xy_m, b.uav_xy_m)
            if env:
                same = same and torch.equal(obs[False], obs[True])
            if not same:
                raise SystemExit(f"{label}: the split kernels changed the states")
        parallel.THREADS = None
        whole, split = (float(np.median(rates[x])) for x in (False, True))
        unit = "env-steps/s" if env else "world-steps/s"
        print(f"  {label:<40} {whole:>9,.0f} / {split:>9,.0f} {unit}, {split / whole:.2f}x "
              "(the same states)")  # fmt: skip
    torch.set_num_threads(1)


VARIANTS = (("none", False, False), ("C Alg. 1", True, False), ("C all", True, True))


def training(scenario, iterations: int, rounds: int) -> None:  # type: ignore[no-untyped-def]
    steps = iterations * scenario.train.num_envs * scenario.train.num_steps_per_env
    steps *= scenario.uav.count
    print(f"\ntraining, {iterations} iterations x {scenario.train.num_envs} envs:")
    print(
        f"{'round':>5} {'C loops':<9} {'collect s':>9} {'update s':>8} {'env-steps/s':>11} {'speed-up':>8}"
    )
    checkpoints = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            base = None
            for name, alg1_on, world_on in VARIANTS:
                qh._NATIVE = alg1_on
                world_loops(world_on)
                out = Path(tmp) / f"r{r}-{name}"
                res = train_policy(
                    scenario, out, iterations=iterations, resume=False, tensorboard=False
                )
                c = sum(x["collect_s"] for x in res.curve)
                u = sum(x["update_s"] for x in res.curve)
                base = c if base is None else base
                ratio = f"{base / c:>7.2f}x" if c != base else ""
                print(
                    f"{r + 1:>5} {name:<9} {c:>9.1f} {u:>8.1f} {steps / (c + u):>11,.0f} {ratio:>8}"
                )
                checkpoints.append(torch.load(res.checkpoint, weights_only=False))
        qh._NATIVE = True
        world_loops(True)
    first = checkpoints[0]
    same = all(
        torch.equal(first[net][n], other[net][n])
        for other in checkpoints[1:]
        for net in ("actor_state_dict", "critic_state_dict")
        for n in first[net]
    )
    print(f"every run trained the same weights, bit for bit: {same}")
    if not same:
        raise SystemExit(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--world-threads", type=int, default=2)
    ap.add_argument("--skip-training", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} thread(s); Algorithm 1's C loops: "
        f"{alg1.status()}; the city's C query: {native_city.status()}; the motion rule: "
        f"{native_motion.status()}; RPGM: {native_rpgm.status()}; RNG: {native_rng.status()}; "
        f"exact's solve: {ex.native_status()}; the row-parallel kernels: {parallel.status()}"
    )
    if alg1.tail_kernel() is None or native_city.kernel() is None:
        raise SystemExit("nothing to compare: the C loops are off here")
    if ex.native_kernel() is not None:
        exact_per_call()
    else:
        print(f"exact's C solve: {ex.native_status()}")
    per_call()
    world_step_rates(args.world_threads)
    if args.world_threads > 1:
        split_rates(args.world_threads)
    torch.set_num_threads(args.threads)
    if not args.skip_training:
        scenario = load_scenario(ROOT / "scenarios" / "paper.yaml", args.set)
        training(scenario, args.iterations, args.rounds)


if __name__ == "__main__":
    main()
