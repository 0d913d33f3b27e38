"""Throughput and optimality of the P2 allocators on realistic K = 22 slots (not a test).

Slots: users 100-250 m from a UAV at 100 m (3-D distance uniform), LoS with the Al-Hourani urban
probability of the elevation angle (a, b) = (9.61, 0.16), path-loss exponents 2.2 (LoS) / 3.5
(NLoS), beta0 = 1e-5 (-50 dB), N0 = 1e-20 W/Hz (-170 dBm/Hz), fading Rician K = 10 (LoS) or
Rayleigh (NLoS); B = 20 MHz, P = 2 W, R_min = 1 Mbps. Prints one table:

- slots/s of every allocator for E = 1 (single slots, one call each) and E = 1024 (one batch);
- for ``exact`` the speed-up over cvxpy + Clarabel solving the same slots one by one
  (lexicographic: two solves per slot; 20 slots timed, extrapolated);
- feasible share, and mean sum-rate gap to ``exact`` (over the slots both solve feasibly) at
  C_f = 500 and 200 Mbps.

A second table uses the slots of ``scenarios/paper.yaml`` itself (K = 22, one UAV at 100 m over
the seeded city, the UAV moved by seeded random displacements; ``--paper-envs`` x
``--paper-steps`` slots) at ``csi: mean`` (the paper's g-bar) and ``csi: instantaneous``, C_f =
500 and 200 Mbps: per allocator the share of ``exact``'s feasible slots it serves feasibly, its
mean gap to ``exact`` there, and the batch time per slot relative to ``exact``'s (one run, so
the ratios hold on a busy machine); for ``dual_ascent`` also its mean / max iterations, the
share stopped by the duality-gap tolerance and the microseconds per slot.

Run: ``python benchmarks/bench_allocation.py [--threads 2] [--seed 0] [--paper-envs 64]``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch

from aeronet.allocation.dual_ascent import DualAscent
from aeronet.allocation.equal import EqualAllocator
from aeronet.allocation.exact import ExactAllocator
from aeronet.allocation.proportional_fair import ProportionalFair
from aeronet.allocation.qos_heuristic import QoSHeuristic
from aeronet.interfaces import Budget

K, H_M = 22, 100.0
B_HZ, P_W, RMIN = 20e6, 2.0, 1e6


def slot_gains(n: int, seed: int) -> torch.Tensor:
    """``a_k = beta_k |g_k|^2 / N0`` [Hz/W] of ``n`` slots, ``(n, K)`` float64."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(100.0, 250.0, (n, K))
    elev = np.degrees(np.arcsin(H_M / d))
    p_los = 1.0 / (1.0 + 9.61 * np.exp(-0.16 * (elev - 9.61)))
    los = rng.random((n, K)) < p_los
    kf = 10.0
    h = np.sqrt(kf / (kf + 1)) + np.sqrt(0.5 / (kf + 1)) * (
        rng.normal(size=(n, K)) + 1j * rng.normal(size=(n, K))
    )
    fading = np.where(los, np.abs(h) ** 2, rng.exponential(size=(n, K)))
    beta = 1e-5 * d ** np.where(los, -2.2, -3.5)
    return torch.from_numpy(beta * fading / 1e-20)


def best_time(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def cvxpy_seconds_per_slot(gain: torch.Tensor, cf: float, slots: int = 20) -> float:
    """Wall time per slot of the lexicographic cvxpy/Clarabel solve (MHz / W / Mbps)."""
    import cvxpy as cp

    t0 = time.perf_counter()
    for row in gain[:slots].numpy():
        a = row / 1e6
        b, p, r, s = (
            cp.Variable(K, nonneg=True),
            cp.Variable(K, nonneg=True),
            cp.Variable(K),
            cp.Variable(K),
        )
        cons = [
            r <= -cp.rel_entr(b, b + cp.multiply(a, p)) / math.log(2.0),
            cp.sum(r) <= cf / 1e6,
            r >= 1.0 - s,
            s >= 0,
            s <= 0.1,
            cp.sum(b) <= B_HZ / 1e6,
            cp.sum(p) <= P_W,
        ]
        first = cp.Problem(cp.Minimize(cp.sum(s)), cons)
        try:
            first.solve(solver=cp.CLARABEL)
            if first.status in ("optimal", "optimal_inaccurate"):
                slack = first.value + 1e-6  # a little room: the second solve is near-degenerate
                cp.Problem(cp.Maximize(cp.sum(r)), [*cons, cp.sum(s) <= slack]).solve(
                    solver=cp.CLARABEL
                )
        except cp.SolverError:  # timing only: a failed solve still took its time
            pass
    return (time.perf_counter() - t0) / slots


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--single", type=int, default=50, help="E = 1 calls timed per allocator")
    parser.add_argument("--paper-envs", type=int, default=64, help="paper-scenario envs (0: skip)")
    parser.add_argument("--paper-steps", type=int, default=8, help="slots per paper-scenario env")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    allocators = {
        "qos_heuristic": QoSHeuristic(),
        "dual_ascent": DualAscent(),
        "exact": ExactAllocator(),
        "equal": EqualAllocator(),
        "proportional_fair": ProportionalFair(),
    }
    gain = slot_gains(1024, args.seed)
    active = torch.ones_like(gain, dtype=torch.bool)
    outs: dict[tuple[str, float], object] = {}
    rows = []
    for name, alloc in allocators.items():
        speed = {}
        for cf in (500e6, 200e6):
            outs[name, cf] = alloc.allocate(gain, active, Budget(B_HZ, P_W, RMIN, cf))
        bud = Budget(B_HZ, P_W, RMIN, 500e6)
        speed[1024] = 1024 / best_time(lambda a=alloc, b=bud: a.allocate(gain, active, b), 3)
        n1 = args.single
        t0 = time.perf_counter()
        for i in range(n1):
            alloc.allocate(gain[i : i + 1], active[i : i + 1], bud)
        speed[1] = n1 / (time.perf_counter() - t0)
        rows.append((name, speed))

    cvx = cvxpy_seconds_per_slot(gain, 500e6)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, K = {K}, seed {args.seed}"
    )
    head = f"{'allocator':<18}{'E=1 slot/s':>12}{'E=1024 slot/s':>15}"
    for cf in (500, 200):
        head += f"{f'feas@{cf}':>10}{f'Mbps@{cf}':>10}{f'gap@{cf}':>9}"
    print(head)
    print("-" * len(head))
    for name, speed in rows:
        line = f"{name:<18}{speed[1]:>12.0f}{speed[1024]:>15.0f}"
        for cf in (500e6, 200e6):
            out, ref = outs[name, cf], outs["exact", cf]
            both = out.feasible & ref.feasible
            gap = 1.0 - out.rate_bps.sum(1)[both] / ref.rate_bps.sum(1)[both]
            gap_txt = f"{100 * float(gap.mean()):8.1f}%" if bool(both.any()) else f"{'-':>9}"
            line += f"{float(out.feasible.double().mean()):>10.3f}{float(out.rate_bps.sum(1).mean()) / 1e6:>10.1f}{gap_txt}"
        print(line)
    exact_speed = dict(rows)["exact"]
    print("-" * len(head))
    print(
        f"cvxpy+Clarabel (lexicographic, 2 solves/slot): {1 / cvx:.1f} slot/s; exact is "
        f"{exact_speed[1024] * cvx:.0f}x faster at E=1024 and {exact_speed[1] * cvx:.0f}x at E=1"
    )
    print("gap = mean (1 - sum rate / exact's) over slots feasible for both; feas = feasible share")
    if args.paper_envs > 0:
        paper_table(allocators, args.paper_envs, args.paper_steps, args.seed)


def paper_slots(csi: str, envs: int, steps: int, seed: int) -> torch.Tensor:
    """Gains ``(envs*steps, K)`` [Hz/W] the allocator sees in scenarios/paper.yaml with ``csi``."""
    from pathlib import Path

    from aeronet.core.simulator import Simulator

    yaml = Path(__file__).resolve().parents[1] / "scenarios" / "paper.yaml"
    sim = Simulator.from_scenario(str(yaml), num_envs=envs, overrides=[f"channel.csi={csi}"])
    sim.reset(seeds=torch.arange(seed, seed + envs))
    gen = torch.Generator().manual_seed(seed)
    out = []
    with torch.no_grad():
        for _ in range(steps):
            move = (torch.rand(envs, sim.num_uavs, 2, generator=gen) * 2 - 1) * sim.step_max_m
            sim.step(move)
            r = sim.record
            fading = torch.ones_like(r.fading_power) if csi == "mean" else r.fading_power
            out.append(r.pathloss_gain.double() * fading.double() / sim.noise_psd_w_per_hz)
    return torch.cat(out).reshape(-1, sim.num_users)


def pct(x: float) -> str:
    """A gap as a percentage, 10 wide: fixed point when visible, scientific when tiny."""
    return f"{100 * x:9.2f}%" if abs(x) >= 1e-4 else f"{100 * x:9.1e}%"


def paper_table(allocators: dict, envs: int, steps: int, seed: int) -> None:
    """Feasibility share and gap against ``exact`` on the paper scenario's own slots."""
    print()
    print(f"paper scenario slots ({envs} envs x {steps} slots, random UAV moves, seed {seed})")
    head = f"{'csi':<14}{'C_f':>5} {'allocator':<18}{'feas|exact':>11}{'gap':>10}{'time/exact':>11}"
    print(head)
    print("-" * len(head))
    dual_lines = []
    for csi in ("mean", "instantaneous"):
        gain = paper_slots(csi, envs, steps, seed)
        active = torch.ones_like(gain, dtype=torch.bool)
        n = gain.shape[0]
        for cf in (500e6, 200e6):
            bud = Budget(B_HZ, P_W, RMIN, cf)
            outs, secs = {}, {}
            for name, alloc in allocators.items():
                secs[name] = best_time(
                    lambda a=alloc, g=gain, m=active, b=bud: a.allocate(g, m, b), 3
                )
                outs[name] = alloc.allocate(gain, active, bud)
            ref = outs["exact"]
            ok = ref.feasible
            for name, out in outs.items():
                both = ok & out.feasible
                gap = 1.0 - out.rate_bps.sum(1)[both] / ref.rate_bps.sum(1)[both]
                share = float(out.feasible[ok].double().mean()) if bool(ok.any()) else math.nan
                gap_txt = pct(float(gap.mean())) if bool(both.any()) else f"{'-':>10}"
                print(
                    f"{csi:<14}{cf / 1e6:>5.0f} {name:<18}{share:>11.3f}{gap_txt}"
                    f"{secs[name] / secs['exact']:>11.2f}"
                )
            _, info = allocators["dual_ascent"].solve(gain, active, bud)
            dual_lines.append(
                f"{csi:<14}{cf / 1e6:>5.0f}{float(info.iterations.mean()):>10.1f}"
                f"{float(info.iterations.max()):>7.0f}{float(info.converged.double().mean()):>11.3f}"
                f"{1e6 * secs['dual_ascent'] / n:>12.1f}{float(ok.double().mean()):>12.3f}"
            )
    print("-" * len(head))
    print("feas|exact = share of exact's feasible slots the allocator serves feasibly; gap = mean")
    print("(1 - sum rate / exact's) over slots feasible for both; time/exact = batch time ratio")
    print()
    print(
        f"{'dual_ascent':<19}{'iters':>10}{'max':>7}{'tol-stop':>11}{'us/slot':>12}{'exact feas':>12}"
    )
    for line in dual_lines:
        print(line)


if __name__ == "__main__":
    main()
