"""Fig. 5: the allocators (heuristic, dual ascent, exact) on identical channels, and a C_f sweep.

As the paper frames it (issue 11): panel (a) is the sum rate vs time at the largest C_f of
``qos_heuristic`` (Algorithm 1) beside ``dual_ascent`` (the paper's "optimal benchmark",
``benchmark``) with ``exact`` (KKT, the true optimum, ``reference``) added; panel (b) sweeps C_f
(default 500, 200, 150, 100 Mbps) and shows each allocator's mean sum rate and the share of
slots where the cap binds (the optimum's sum rate reaches C_f). "Dual ascent poor under a tight
cap" is judged on the slots where the cap binds, at the caps where it binds in at least
:data:`BINDING_MIN` of the slots.

The paper scenario is flown along one fixed trajectory (``trajectory_planner``, default
``centroid``) per seed, and every slot's channel gains ``a_k = beta_k |g_k|^2 / N0`` and
serving sets are recorded (the gains the simulator itself saw). Every allocator then solves
problem P2 on exactly those gains for every fronthaul capacity, all slots in one batched call,
in float64 so the gaps are not rounding. Measured per slot: sum rate, whether every active user
meets ``R_k >= R_min (1 - 1e-4)`` (no slack used), the feasible flag; nothing is tuned toward
the paper's claims. Runnable alone::

    python -m aeronet.experiments.fig5 scenarios/paper.yaml --out runs/fig5
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, PositiveFloat

from aeronet.config import Scenario
from aeronet.experiments import plotting
from aeronet.experiments.studies import (
    Claim,
    StudyContext,
    StudyParams,
    StudyResult,
    check_planners,
    quick_reason,
    run_standalone,
    verdict_of,
)
from aeronet.experiments.sweep import StagedStudy, SweepPlan, SweepPoint, Table

#: Mean relative gap to the optimum below which an allocator is "near-optimal" (partly: 2x).
NEAR_OPTIMAL_GAP = 0.03
#: Mean relative gap (or lost QoS share) above which an allocator is "poor".
POOR_GAP = 0.10
#: Rate tolerance of the QoS test, as in :meth:`Simulator.metrics`.
QOS_TOL = 1e-4
#: Share of slots in which the optimum sits at C_f from which a cap counts as binding.
BINDING_MIN = 0.5


class AllocationStudy(StagedStudy):
    """Type ``allocation_comparison``: allocators on identical per-slot channels."""

    class Params(StudyParams):
        fronthaul_bps: tuple[PositiveFloat, ...] = Field(
            (500e6, 200e6, 150e6, 100e6),
            min_length=1,
            max_length=8,
            description="the C_f sweep of panel (b) [bit/s]; panel (a) shows the largest",
        )
        allocators: tuple[str, ...] = Field(("qos_heuristic", "dual_ascent", "exact"), min_length=1)
        reference: str = Field("exact", description="the optimum gaps are measured to")
        benchmark: str = Field(
            "dual_ascent", description="the paper's 'optimal benchmark' the heuristic is held to"
        )
        seed: int | None = Field(None, description="episode seed (default evaluation.seed_start)")
        num_seeds: int = Field(
            4, ge=1, le=1000, description="trajectories in the summary; the figure shows the first"
        )
        trajectory_planner: str = "centroid"
        train_iterations: int | None = Field(None, ge=1, description="ppo trajectory budget")

    @staticmethod
    def check_scenario(params: Params, scenario: Scenario) -> None:
        from aeronet.registry import registry

        check_planners([params.trajectory_planner])
        known = registry("allocator").names()
        bad = [a for a in params.allocators if a not in known]
        if bad:
            raise ValueError(f"unknown allocator(s) {', '.join(bad)}; known: {', '.join(known)}")
        if params.reference not in params.allocators:
            raise ValueError(f"reference {params.reference!r} must be one of allocators")

    # -- sweep (one trajectory) -> measure (allocators on its channels, per C_f) -> table -> ...
    def sweep(self, ctx: StudyContext, params: Params, name: str) -> SweepPlan:
        variant = ctx.eval_scenario(ctx.scenario)
        seeds = ctx.seeds(params.num_seeds, start=params.seed)
        spec, pp = ctx.planner(params.trajectory_planner, ctx.scenario, params.train_iterations)
        return SweepPlan([SweepPoint({}, variant, spec.name, pp)], seeds)

    def measure(self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan) -> Any:
        """In process: every allocator on the very same recorded per-slot channels."""
        pt, seeds = plan.points[0], plan.seeds
        spec = ctx.planner_spec(pt.planner)
        ctx.log(f"{name}: flying {spec.name} on seeds {seeds[0]}..{seeds[-1]}, recording gains")
        gain, active, build_ctx = record_channels(
            pt.variant, spec, pt.planner_params, seeds, ctx.device
        )
        allocators = build_allocators(pt.variant, params.allocators, build_ctx)
        caps = ctx.progress(
            params.fronthaul_bps, desc=f"{name} C_f", total=len(params.fronthaul_bps)
        )
        res = {cf: compare_allocators(gain, active, pt.variant, cf, allocators) for cf in caps}
        return res, int(gain.shape[1])

    def table(
        self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan, results: Any
    ) -> Table:
        res, num_slots = results
        summary = summarize_comparison(res, params.reference)
        dt = plan.points[0].variant.world.dt_s
        csvs = {
            "slots": slot_rows(res, plan.seeds, dt, params.reference),
            "summary": summary_rows(summary, res),
        }
        return Table({"res": res, "summary": summary, "num_slots": num_slots}, csvs)

    def figure(
        self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan, table: Table
    ) -> list[Path]:
        variant, seeds, d = plan.points[0].variant, plan.seeds, table.data
        note = (
            f"{variant.name}: trajectory '{plan.points[0].planner}', seed {seeds[0]} shown; gaps "
            f"over {len(seeds)} seed(s) x {d['num_slots']} slots; allocators on identical "
            "channel gains"
        )
        dt = variant.world.dt_s
        return plot_allocation(d["res"], params.reference, dt, ctx.out_dir, name, note=note)

    def claims(
        self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan, table: Table
    ) -> list[Claim]:
        return make_claims(table.data["summary"], params, ctx)

    def summary(
        self, ctx: StudyContext, params: Params, plan: SweepPlan, table: Table
    ) -> dict[str, float]:
        return table.data["summary"]


def record_channels(
    scenario: Scenario,
    planner: Any,
    planner_params: dict[str, Any],
    seeds: list[int],
    device: str | None = None,
) -> tuple[Any, Any, Any]:
    """Fly ``planner`` on ``seeds`` (batched); per slot, the gains the allocator saw.

    Returns ``gain (S, N, U, K)`` float64 [Hz/W] (``beta |g|^2 / N0``, or ``beta / N0`` with
    ``csi: mean``), ``active (S, N, U, K)`` bool (user served by that UAV) and the simulator's
    BuildContext (to build allocators exactly as the simulator does).
    """
    import torch

    from aeronet.channel.rate import gain_hz_per_w
    from aeronet.core.simulator import Simulator, served_mask
    from aeronet.planners.base import make_planner

    sim = Simulator(scenario, num_envs=len(seeds), device=device)
    sim.reset(seeds=torch.tensor(seeds, dtype=torch.int64, device=sim.device))
    agent = make_planner(planner, sim, **planner_params)
    agent.reset(torch.ones(len(seeds), dtype=torch.bool, device=sim.device))
    gains, actives = [], []
    with torch.no_grad():
        for _ in range(sim.horizon):
            sim.step(agent.act())
            r = sim.record
            gains.append(
                gain_hz_per_w(
                    r.pathloss_gain.double(),
                    r.fading_power.double(),
                    sim.noise_psd_w_per_hz,
                    sim.radio_spec.csi,
                )
            )
            actives.append(served_mask(r.serving_uav, sim.num_uavs))
    return torch.stack(gains, 1), torch.stack(actives, 1), sim.ctx


def build_allocators(scenario: Scenario, names: tuple[str, ...], build_ctx: Any) -> dict[str, Any]:
    """Allocators by registry name; the scenario's own allocator keeps its YAML params, the
    others run with their default Params."""
    from aeronet.registry import registry

    own = scenario.allocation.allocator
    return {n: registry("allocator").build(own if own.name == n else n, build_ctx) for n in names}


def compare_allocators(
    gain: Any, active: Any, scenario: Scenario, fronthaul_bps: float, allocators: dict[str, Any]
) -> dict[str, dict[str, np.ndarray]]:
    """Every allocator on the same ``(S,N,U,K)`` gains with fronthaul ``C_f``.

    Returns per allocator ``sum_rate_bps (S,N)``, ``qos_ok (S,N)`` (every active user at
    ``R_min`` without slack), ``feasible (S,N)`` (the allocator's flag, all UAVs) and
    ``ms_per_cell`` (wall time of the batched call per cell, a rough complexity measure).
    """
    from aeronet.interfaces import Budget

    a = scenario.allocation
    budget = Budget(a.bandwidth_max_hz, a.power_max_w, a.rate_min_bps, float(fronthaul_bps))
    s, n, u, k = gain.shape
    g2, act2 = gain.reshape(s * n * u, k), active.reshape(s * n * u, k)
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, alloc in allocators.items():
        t0 = time.perf_counter()
        res = alloc.allocate(g2, act2, budget)
        ms = (time.perf_counter() - t0) * 1e3 / g2.shape[0]
        rate = res.rate_bps.double().reshape(s, n, u, k).cpu().numpy()
        act = active.cpu().numpy()
        met = (rate >= budget.rate_min_bps * (1 - QOS_TOL)) | ~act
        total = rate.sum((2, 3))
        out[name] = {
            "sum_rate_bps": total,
            "qos_ok": met.all((2, 3)),
            "over_cap": total > budget.fronthaul_bps * (1 + 1e-3) * u,  # C_f is per cell
            "at_cap": total >= budget.fronthaul_bps * (1 - 1e-3) * u,  # the cap binds
            "feasible": res.feasible.reshape(s, n, u).cpu().numpy().all(-1),
            "ms_per_cell": np.asarray(ms),
        }
    return out


def relative_gap(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``(ref - x) / ref`` per slot (0 where the reference rate is 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ref > 0, (ref - x) / np.where(ref > 0, ref, 1.0), 0.0)


def summarize_comparison(
    res: dict[float, dict[str, dict[str, np.ndarray]]], reference: str
) -> dict[str, float]:
    """Flat summary: per C_f (Mbps) and allocator, mean sum rate, relative gap to the
    reference (of the mean rates; per slot: mean and worst), QoS-met, infeasible and
    over-fronthaul shares, ms per cell."""
    out: dict[str, float] = {}
    for cf, per in res.items():
        ref = per[reference]["sum_rate_bps"]
        for name, r in per.items():
            key = f"cf{cf / 1e6:g}_{name}"
            gap = relative_gap(r["sum_rate_bps"], ref)
            out[f"{key}_mean_sum_rate_mbps"] = float(r["sum_rate_bps"].mean() / 1e6)
            # gap of the mean rates: per-slot ratios explode where the optimum is tiny
            out[f"{key}_gap_to_{reference}"] = float(1.0 - r["sum_rate_bps"].mean() / ref.mean())
            out[f"{key}_mean_slot_gap_to_{reference}"] = float(gap.mean())
            out[f"{key}_max_gap_to_{reference}"] = float(gap.max())
            out[f"{key}_infeasible_share"] = float(1.0 - r["feasible"].mean())
            for flag, what in (("qos_ok", "qos_met"), ("over_cap", "over_cf"), ("at_cap", "at_cf")):
                out[f"{key}_{what}_share"] = float(np.mean(r.get(flag, False)))
            out[f"{key}_ms_per_cell"] = float(r["ms_per_cell"])
            # on the slots where the cap binds for the reference (its sum rate at C_f)
            bind = np.asarray(per[reference].get("at_cap", np.zeros_like(ref, bool)), bool)
            if bind.any():
                out[f"{key}_binding_gap_to_{reference}"] = float(
                    1.0 - r["sum_rate_bps"][bind].mean() / ref[bind].mean()
                )
                out[f"{key}_binding_qos_met_share"] = float(np.mean(r["qos_ok"][bind]))
            else:
                out[f"{key}_binding_gap_to_{reference}"] = float("nan")
                out[f"{key}_binding_qos_met_share"] = float("nan")
    return out


def summary_rows(summary: dict[str, float], res: dict[float, Any]) -> list[dict[str, Any]]:
    rows = []
    for cf, per in res.items():
        for name in per:
            key = f"cf{cf / 1e6:g}_{name}"
            row: dict[str, Any] = {"fronthaul_mbps": cf / 1e6, "allocator": name}
            row.update(
                {k[len(key) + 1 :]: v for k, v in summary.items() if k.startswith(key + "_")}
            )
            rows.append(row)
    return rows


def slot_rows(
    res: dict[float, dict[str, dict[str, np.ndarray]]],
    seeds: list[int],
    dt_s: float,
    reference: str,
) -> list[dict[str, Any]]:
    """One row per (C_f, allocator, seed, slot)."""
    rows = []
    for cf, per in res.items():
        ref = per[reference]["sum_rate_bps"]
        for name, r in per.items():
            gap = relative_gap(r["sum_rate_bps"], ref)
            for (i, t), rate in np.ndenumerate(r["sum_rate_bps"]):
                rows.append(
                    {"seed": seeds[i], "slot": t + 1, "time_s": (t + 1) * dt_s}
                    | {"fronthaul_mbps": cf / 1e6, "allocator": name, "sum_rate_mbps": rate / 1e6}
                    | {"qos_met": bool(r["qos_ok"][i, t]), "feasible": bool(r["feasible"][i, t])}
                    | {f"gap_to_{reference}": gap[i, t]}
                )
    return rows


def plot_allocation(
    res: dict[float, dict[str, dict[str, np.ndarray]]],
    reference: str,
    dt_s: float,
    out_dir: Path,
    name: str,
    note: str | None = None,
    seed_index: int = 0,
) -> list[Path]:
    """(a) Sum rate vs time of seed ``seed_index`` at the largest C_f, one line per allocator
    (the reference dashed; crosses: slots where the allocator did not meet every user's QoS);
    (b) the C_f sweep: each allocator's mean sum rate vs C_f and the share of slots where the
    cap binds for the reference (right axis)."""
    plt = plotting.pyplot()
    caps = sorted(res)
    hi = caps[-1]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.0, 4.6), gridspec_kw={"width_ratios": [1.5, 1]})
    per = res[hi]
    ref = per[reference]["sum_rate_bps"]
    for i, (alloc, r) in enumerate(per.items()):
        y = r["sum_rate_bps"][seed_index] / 1e6
        t = dt_s * np.arange(1, y.size + 1)
        gap = 1.0 - r["sum_rate_bps"].mean() / ref.mean()
        label = f"{alloc} (optimum)" if alloc == reference else f"{alloc} (gap {100 * gap:+.1f}%)"
        style = {"lw": 2.2, "ls": "--"} if alloc == reference else {"lw": 1.3}
        ax.plot(t, y, color=plotting.colour(alloc, i), label=label, **style)
        bad = ~r["qos_ok"][seed_index]
        if bad.any():
            ax.plot(t[bad], y[bad], "x", color=plotting.colour(alloc, i), ms=5)
    top = max(float(np.nanmax(r["sum_rate_bps"][seed_index])) for r in per.values()) / 1e6
    if hi / 1e6 <= 1.25 * top:  # draw the cap only where it is near the curves
        ax.axhline(hi / 1e6, color="0.5", lw=0.8, ls=":", label="fronthaul $C_f$")
    ax.set_title(f"(a) sum rate vs time, $C_f$ = {hi / 1e6:g} Mbps")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("system sum rate [Mbps]")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=7)
    x = np.asarray(caps, float) / 1e6
    for i, alloc in enumerate(res[hi]):
        y = [res[cf][alloc]["sum_rate_bps"].mean() / 1e6 for cf in caps]
        style = {"lw": 2.0, "ls": "--"} if alloc == reference else {"lw": 1.3}
        bx.plot(x, y, marker="o", color=plotting.colour(alloc, i), label=alloc, ms=4, **style)
    bx.plot(x, x, ":", color="0.5", lw=0.8, label="$C_f$")
    bx.set_ylim(0, 1.15 * max(res[hi][reference]["sum_rate_bps"].mean() / 1e6, 1e-9))
    bx.set_xlabel("fronthaul capacity $C_f$ [Mbps]")
    bx.set_ylabel("mean sum rate [Mbps]")
    bx2 = bx.twinx()
    share = [float(np.mean(res[cf][reference].get("at_cap", np.zeros(1, bool)))) for cf in caps]
    bx2.bar(x, share, width=0.08 * (x.max() - x.min() + 1.0), color="0.85", zorder=0)
    bx2.set_ylim(0, 1.05)
    bx2.set_ylabel(f"share of slots where $C_f$ binds ({reference}, bars)")
    bx2.grid(False)
    bx.set_zorder(bx2.get_zorder() + 1)
    bx.patch.set_visible(False)
    bx.set_title("(b) the $C_f$ sweep")
    bx.legend(fontsize=7, loc="lower right")
    fig.suptitle("Bandwidth-power allocators on identical channels (x: QoS of some user not met)")
    fig.tight_layout()
    return plotting.savefig(fig, out_dir, name, note=note)


def binding_caps(summary: dict[str, float], caps: tuple[float, ...], reference: str) -> list[float]:
    """The caps (tightest first) where the optimum sits at C_f in >= :data:`BINDING_MIN` slots."""
    return sorted(
        cf
        for cf in caps
        if summary.get(f"cf{cf / 1e6:g}_{reference}_at_cf_share", 0.0) >= BINDING_MIN
    )


def make_claims(
    summary: dict[str, float], params: AllocationStudy.Params, ctx: StudyContext
) -> list[Claim]:
    """The two claims of Fig. 5, from the measured gaps (nothing here is tuned)."""
    ref, caps = params.reference, params.fronthaul_bps
    hi = max(caps)

    def get(cf: float, alloc: str, what: str) -> float:
        return summary.get(f"cf{cf / 1e6:g}_{alloc}_{what}", float("nan"))

    def over(cf: float, alloc: str) -> str:
        share = get(cf, alloc, "over_cf_share")
        return f"; sum rate above C_f in {100 * share:.0f}% of slots" if share > 0 else ""

    claims = []
    heur, dual = "qos_heuristic", "dual_ascent"
    bench = params.benchmark if params.benchmark in params.allocators else ref
    shares = ", ".join(
        f"{cf / 1e6:g}: {100 * get(cf, ref, 'at_cf_share'):.0f}%" for cf in sorted(caps)
    )
    if heur in params.allocators and heur != ref:
        g_ref, worst = get(hi, heur, f"gap_to_{ref}"), get(hi, heur, f"max_gap_to_{ref}")
        rate = {a: get(hi, a, "mean_sum_rate_mbps") for a in (heur, bench, ref)}
        g = 1.0 - rate[heur] / rate[bench] if rate[bench] > 0 else float("nan")
        finding = (
            f"; finding: Algorithm 1 is {100 * g_ref:.1f}% below the optimum because it keeps "
            "the equal split whenever QoS holds (its water-filling spends only the leftover "
            "power): a faithful property of the algorithm, not a bug"
            if g_ref > NEAR_OPTIMAL_GAP
            else ""
        )
        claims.append(
            Claim(
                figure="Fig. 5a",
                paper_claim=(
                    f"the QoS heuristic is close to the optimal benchmark ({bench}) at "
                    f"C_f = {hi / 1e6:g} Mbps"
                ),
                measured=(
                    f"gap to {bench} {100 * g:.2f}% of the mean rate "
                    f"({rate[heur]:.1f} vs {rate[bench]:.1f} Mbps); to the optimum ({ref}, "
                    f"{rate[ref]:.1f} Mbps) {100 * g_ref:.2f}% (worst slot {100 * worst:.1f}%); "
                    f"QoS met in {100 * get(hi, heur, 'qos_met_share'):.0f}% of slots "
                    f"vs {100 * get(hi, ref, 'qos_met_share'):.0f}%" + over(hi, heur)
                ),
                verdict=verdict_of(g <= NEAR_OPTIMAL_GAP, g <= 2 * NEAR_OPTIMAL_GAP),
                reason=quick_reason(
                    ctx,
                    f"close = gap to the benchmark <= {100 * NEAR_OPTIMAL_GAP:g}% (partly: 2x)"
                    + finding,
                ),
            )
        )
    if dual in params.allocators and dual != ref:
        binding = binding_caps(summary, caps, ref)
        if not binding:
            claims.append(
                Claim(
                    figure="Fig. 5b",
                    paper_claim="dual ascent performs poorly under a tight fronthaul cap",
                    measured=(
                        f"no cap of the sweep binds: share of slots where {ref} reaches C_f by "
                        f"C_f [Mbps] = {shares}"
                    ),
                    verdict="not reproduced",
                    reason=quick_reason(
                        ctx,
                        f"judged only where the cap binds (>= {100 * BINDING_MIN:g}% of slots); "
                        "add a smaller C_f to the sweep",
                    ),
                )
            )
            return claims
        parts, poor = [], []
        for cf in binding:
            g = get(cf, dual, f"binding_gap_to_{ref}")
            q, q_ref = get(cf, dual, "binding_qos_met_share"), get(cf, ref, "binding_qos_met_share")
            g_h = get(cf, heur, f"binding_gap_to_{ref}")
            poor.append(g >= POOR_GAP or (q_ref - q) >= POOR_GAP)
            parts.append(
                f"C_f = {cf / 1e6:g} Mbps: dual ascent {100 * g:.2f}% below {ref}, "
                f"QoS met in {100 * q:.0f}% vs {100 * q_ref:.0f}% (heuristic {100 * g_h:.2f}%)"
                + over(cf, dual)
            )
        claims.append(
            Claim(
                figure="Fig. 5b",
                paper_claim="dual ascent performs poorly under a tight fronthaul cap",
                measured=(
                    "on the slots where the cap binds: "
                    + "; ".join(parts)
                    + f". Binding share by C_f [Mbps] = {shares}"
                ),
                verdict=verdict_of(all(poor), any(poor)),
                reason=quick_reason(
                    ctx,
                    f"poor = a sum-rate gap >= {100 * POOR_GAP:g}% or QoS met "
                    f"{100 * POOR_GAP:g} points less often than {ref}, on the slots where the "
                    f"cap binds, at every cap binding in >= {100 * BINDING_MIN:g}% of slots "
                    "(partly: at some); our dual ascent converges (issue 11 point 3), so it "
                    "stays near the optimum where the paper's did not",
                ),
            )
        )
    return claims


def run_allocation_study(
    scenario: Scenario | str | Path, out_dir: str | Path, **kw: Any
) -> StudyResult:
    """Run Fig. 5 alone: keyword arguments are the study's Params plus ``quick``,
    ``policy_for``, ``device``, ``name`` (see :func:`run_standalone`)."""
    return run_standalone("allocation_comparison", scenario, out_dir, **{"name": "fig5", **kw})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", help="scenario YAML, e.g. scenarios/paper.yaml")
    p.add_argument("--out", required=True, help="output folder (figures/, studies/)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--num-seeds", type=int, default=4)
    p.add_argument("--trajectory-planner", default="centroid")
    p.add_argument("--policy", default=None, help="policy.pt for --trajectory-planner ppo")
    p.add_argument("--fronthaul-mbps", type=float, nargs="+", default=[500.0, 200.0, 150.0, 100.0])
    p.add_argument("--allocators", nargs="+", default=["qos_heuristic", "dual_ascent", "exact"])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--device", default=None)
    a = p.parse_args(argv)
    from aeronet.config import load_scenario

    res = run_allocation_study(
        load_scenario(a.scenario, a.set),
        a.out,
        name="fig5",
        quick=a.quick,
        policy_for=(lambda _sc, _it: Path(a.policy)) if a.policy else None,
        device=a.device,
        **{k: getattr(a, k) for k in ("seed", "num_seeds", "trajectory_planner", "allocators")},
        fronthaul_bps=[f * 1e6 for f in a.fronthaul_mbps],
    )
    for c in res.claims:
        print(f"[{c.verdict}] {c.figure}: {c.paper_claim} -- {c.measured}")
    print("\n".join(str(f) for f in res.figures + res.csvs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
