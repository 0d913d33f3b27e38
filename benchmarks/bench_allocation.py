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

Run: ``python benchmarks/bench_allocation.py [--threads 2] [--seed 0]``.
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
        repeats = 1 if name == "dual_ascent" else 3
        speed[1024] = 1024 / best_time(lambda a=alloc, b=bud: a.allocate(gain, active, b), repeats)
        n1 = max(args.single // 5, 5) if name == "dual_ascent" else args.single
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


if __name__ == "__main__":
    main()
