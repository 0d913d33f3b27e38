"""Robustness: the planner comparison and each figure's headline number in other regimes.

Issue 11 / SPEC section 6: the figures are judged at the paper's mean CSI; this study repeats
the planner comparison and the headline number of every figure claim, on reduced grids, in a
few *regimes* (scenario variants), and says for each result in which regimes it holds. The
default regimes are the scenario's CSI mode as the baseline (``mean`` in ``paper.yaml``),
``instantaneous`` and ``statistical`` CSI, and the NLoS path-loss exponent
``channel.model.params.alpha_nlos = 3.0`` (the ``rician_rayleigh`` plugin's param; 3.5 in the
paper) at the scenario's CSI.

What is measured per regime (the reduced grids; nothing here is tuned):

- **planners**: ``ppo`` and the baselines (default ``greedy, kmeans_hover, centroid, random``) on
  ``num_seeds`` held-out seeds: mean sum rate, QoS satisfaction, infeasible share, outage share.
  ``ppo`` is the run's main policy in the baseline regime and, elsewhere, the main policy
  fine-tuned for ``finetune_iterations`` PPO iterations on the regime (``init_from``: the
  observation does not depend on the regime), through ``ctx.policy_for`` (cached).
- **Fig. 4** (best altitude) and **Fig. 6** (higher H fluctuates less): one ``hover_planner``
  sweep over ``altitudes_m`` at the scenario's K (Fig. 6 uses K = 20 and ppo in the main study;
  here the hover baseline keeps it cheap). Fig. 6's std is over feasible slots.
- **Fig. 5**: the allocators on the channels of a ``centroid`` trajectory (``fig5_seeds``
  seeds): Algorithm 1's gap to dual ascent at the largest C_f, and dual ascent's gap to
  ``exact`` on the slots where the smallest C_f binds.
- **Fig. 7** (smaller K is smoother): the hover sweep over ``num_users``, CV over feasible
  slots.

A claim is "reproduced" when it holds in every regime, "partly" when in some (the regimes named),
"not reproduced" in none.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, PositiveFloat, PositiveInt

from aeronet.config import Scenario, with_overrides
from aeronet.experiments import fig5, plotting, timeseries
from aeronet.experiments.studies import (
    Claim,
    StudyContext,
    StudyParams,
    StudyResult,
    check_planners,
    quick_reason,
    run_standalone,
)
from aeronet.experiments.sweep import StagedStudy, SweepPlan, SweepPoint, Table, per_seed_results

#: The default regimes: name -> scenario overrides (the baseline first).
DEFAULT_REGIMES: dict[str, tuple[str, ...]] = {
    "baseline": (),
    "instantaneous": ("channel.csi=instantaneous",),
    "statistical": ("channel.csi=statistical",),
    "alpha_nlos_3": ("channel.model.params.alpha_nlos=3.0",),
}
#: The best altitude counts as "near 150 m" inside this band [m] (Fig. 4's claim).
BEST_H_BAND_M = (100.0, 200.0)


class RobustnessParams(StudyParams):
    regimes: dict[str, tuple[str, ...]] = Field(
        default_factory=lambda: dict(DEFAULT_REGIMES),
        min_length=1,
        description="name -> scenario overrides; the first is the baseline",
    )
    planners: tuple[str, ...] = Field(
        ("ppo", "greedy", "kmeans_hover", "centroid", "random"), min_length=1
    )
    num_seeds: int = Field(4, ge=1, le=1000, description="held-out seeds per planner and regime")
    finetune_iterations: int = Field(
        5, ge=1, description="PPO iterations fine-tuning the main policy per regime"
    )
    hover_planner: str = Field("kmeans_hover", description="planner of the H and K sweeps")
    altitudes_m: tuple[PositiveFloat, ...] = Field((50.0, 100.0, 150.0, 200.0, 300.0), min_length=1)
    num_users: tuple[PositiveInt, ...] = Field((20, 35, 50), min_length=1)
    sweep_seeds: int = Field(3, ge=1, le=1000, description="seeds per point of the H / K sweeps")
    fig5_seeds: int = Field(2, ge=1, le=100)
    fronthaul_bps: tuple[PositiveFloat, ...] = Field((500e6, 100e6), min_length=1)


@dataclass
class Regimes:
    """The measured numbers: ``planners[regime][planner]`` summaries, ``h[regime]`` and
    ``k[regime]`` the :class:`~aeronet.experiments.timeseries.Sweep` s, ``alloc[regime]`` the
    Fig. 5 summary (``fig5.summarize_comparison``)."""

    names: list[str]
    planners: dict[str, dict[str, dict[str, float]]]
    h: dict[str, timeseries.Sweep]
    k: dict[str, timeseries.Sweep]
    alloc: dict[str, dict[str, float]]


def regime_variant(scenario: Scenario, overrides: tuple[str, ...]) -> Scenario:
    """``scenario`` with a regime's overrides, validated without its studies (validating the
    variant must not re-check this study)."""
    from aeronet.config import apply_override, validate_scenario

    data = copy.deepcopy(scenario.to_dict())
    data["studies"] = {}
    for o in overrides:
        apply_override(data, o)
    return validate_scenario(data, source="variant")


def not_applicable(overrides: tuple[str, ...], scenario: Scenario) -> str | None:
    """Why a regime does not apply to ``scenario`` (None: it applies).

    A regime that sets a param of the ``rician_rayleigh`` channel (e.g. ``alpha_nlos``) does not
    apply to a scenario whose channel plugin has no such param (e.g. ``tr36777_uma``): it is
    skipped and the report says so. A key that no channel plugin here knows is a typo and
    fails at load time.
    """
    from aeronet.registry import registry

    prefix = "channel.model.params."
    own = registry("channel").get(scenario.channel.model.name).Params.model_fields
    paper = registry("channel").get("rician_rayleigh").Params.model_fields
    for o in overrides:
        key = o.split("=", 1)[0].strip()
        if key.startswith(prefix):
            param = key[len(prefix) :].split(".")[0]
            if param not in own and param in paper:
                return (
                    f"sets {param}, a param of rician_rayleigh, but the scenario's channel is "
                    f"{scenario.channel.model.name}"
                )
    return None


class RobustnessStudy(StagedStudy):
    """Type ``robustness`` (module docstring)."""

    Params = RobustnessParams

    @staticmethod
    def check_scenario(params: RobustnessParams, scenario: Scenario) -> None:
        check_planners([*params.planners, params.hover_planner])
        for name, overrides in params.regimes.items():
            if not_applicable(overrides, scenario) is not None:
                continue  # a param of another channel plugin: skipped at run time, said so
            try:
                regime_variant(scenario, overrides)
            except Exception as exc:  # the override's own error, with the regime named
                raise ValueError(f"robustness regime {name!r}: {exc}") from None
        groups = scenario.users.num_groups * scenario.users.group_size
        low = [k for k in params.num_users if k < groups]
        if low:
            raise ValueError(f"num_users {low} are fewer than the scenario's group members")

    # -- sweep: every regime's variants and policies -----------------------------------------
    def sweep(self, ctx: StudyContext, params: RobustnessParams, name: str) -> SweepPlan:
        skipped = {
            r: why
            for r, o in params.regimes.items()
            if (why := not_applicable(o, ctx.scenario)) is not None
        }
        for r, why in skipped.items():
            ctx.log(f"{name}: regime {r} skipped: {why}")
        names = [r for r in params.regimes if r not in skipped]
        variants = {r: ctx.variant(list(params.regimes[r])) for r in names}
        points: list[SweepPoint] = []
        how = ""
        main = None
        if "ppo" in params.planners and not ctx.quick:
            main = ctx.policy(ctx.scenario)
            ctx.prefetch_policies(
                [
                    (variants[r], params.finetune_iterations, main)
                    for r in names
                    if params.regimes[r]
                ]
            )
        for r in names:
            for planner in params.planners:
                pp: dict[str, Any] = {}
                if planner == "ppo":
                    if main is None:
                        main = ctx.policy(ctx.scenario)
                    if not params.regimes[r] or ctx.quick:  # quick: as Fig. 4, no fine-tune
                        pp = {"policy_path": str(main)}
                    else:
                        ctx.log(f"{name}: ppo fine-tune for regime {r}")
                        path = ctx.policy(variants[r], params.finetune_iterations, init_from=main)
                        pp = {"policy_path": str(path)}
                points.append(
                    SweepPoint({"regime": r, "planner": planner}, variants[r], planner, pp)
                )
        if "ppo" in params.planners:
            how = (
                "the main policy (quick run: in every regime)"
                if ctx.quick
                else f"the main policy in the baseline, fine-tuned for "
                f"{ctx.iterations(params.finetune_iterations)} PPO iterations per other regime"
            )
        hs, ks = ctx.grid(params.altitudes_m), ctx.grid(params.num_users)
        sweeps = []
        for r in names:
            for h in hs:
                v = with_overrides(variants[r], [f"uav.altitude_m={h}"])
                sweeps.append(SweepPoint({"regime": r, "altitude_m": h}, v, params.hover_planner))
            for k in ks:
                v = with_overrides(variants[r], [f"users.num_users={k}"])
                sweeps.append(SweepPoint({"regime": r, "num_users": k}, v, params.hover_planner))
        return SweepPlan(
            points,
            ctx.seeds(params.num_seeds),
            how,
            extra={
                "sweeps": sweeps,
                "sweep_seeds": ctx.seeds(params.sweep_seeds),
                "names": names,
                "skipped": skipped,
            },
        )

    # -- measure: cells for the planners and the sweeps, Fig. 5 in process ------------------
    def measure(
        self, ctx: StudyContext, params: RobustnessParams, name: str, plan: SweepPlan
    ) -> dict[str, Any]:
        cells = [
            ctx.cell(
                name, p.key, p.variant, ctx.planner_spec(p.planner), p.planner_params, plan.seeds
            )
            for p in plan.points
        ]
        sweep_seeds = plan.extra["sweep_seeds"]
        sweeps: list[SweepPoint] = plan.extra["sweeps"]
        cells += [
            ctx.cell(name, p.key, p.variant, ctx.planner_spec(p.planner), {}, sweep_seeds, True)
            for p in sweeps
        ]
        rows = ctx.run_cells(name, cells)
        n = len(plan.points)
        alloc = {}
        for r in plan.extra["names"]:
            variant = ctx.eval_scenario(
                next(p.variant for p in plan.points if p.key["regime"] == r)
            )
            seeds = ctx.seeds(params.fig5_seeds)
            gain, active, bctx = fig5.record_channels(
                variant, ctx.planner_spec("centroid"), {}, seeds, ctx.device
            )
            allocs = fig5.build_allocators(variant, ("qos_heuristic", "dual_ascent", "exact"), bctx)
            res = {
                cf: fig5.compare_allocators(gain, active, variant, cf, allocs)
                for cf in params.fronthaul_bps
            }
            alloc[r] = fig5.summarize_comparison(res, "exact")
        return {"planners": rows[:n], "sweeps": rows[n:], "alloc": alloc}

    def table(
        self,
        ctx: StudyContext,
        params: RobustnessParams,
        name: str,
        plan: SweepPlan,
        results: dict[str, Any],
    ) -> Table:
        names = list(plan.extra["names"])
        planners: dict[str, dict[str, dict[str, float]]] = {r: {} for r in names}
        planner_rows = []
        for p, row in zip(plan.points, results["planners"]):
            s = row["summary"]
            planners[p.key["regime"]][p.planner] = s
            planner_rows.append({"regime": p.key["regime"], "planner": p.planner, **s})
        sweeps: list[SweepPoint] = plan.extra["sweeps"]
        grouped = per_seed_results(results["sweeps"])
        h: dict[str, timeseries.Sweep] = {}
        k: dict[str, timeseries.Sweep] = {}
        sweep_rows = []
        for r in names:
            for axis, out, key in (
                (h, "altitude_m", "uav.altitude_m"),
                (k, "num_users", "users.num_users"),
            ):
                idx = [i for i, p in enumerate(sweeps) if p.key["regime"] == r and out in p.key]
                values = [float(sweeps[i].key[out]) for i in idx]
                axis[r] = timeseries.sweep_of(
                    ctx, f"{name}[{r}]", key, values, [grouped[i] for i in idx], 0.5
                )
                for v, st in zip(values, axis[r].stats):
                    sweep_rows.append({"regime": r, "swept": out, "value": v, **st})
        alloc_rows = [{"regime": r, **s} for r, s in results["alloc"].items()]
        data = Regimes(names, planners, h, k, results["alloc"])
        return Table(data, {"planners": planner_rows, "sweeps": sweep_rows, "fig5": alloc_rows})

    def figure(
        self, ctx: StudyContext, params: RobustnessParams, name: str, plan: SweepPlan, table: Table
    ) -> list[Path]:
        d: Regimes = table.data
        plt = plotting.pyplot()
        fig, (a, b) = plt.subplots(1, 2, figsize=(11.0, 4.0))
        width = 0.8 / max(1, len(params.planners))
        x = np.arange(len(d.names))
        for i, planner in enumerate(params.planners):
            y = [d.planners[r][planner]["mean_sum_rate_mbps"] for r in d.names]
            a.bar(x + i * width, y, width, label=planner, color=plotting.colour(planner, i))
        a.set_xticks(x + width * (len(params.planners) - 1) / 2, d.names, fontsize=8)
        a.set_ylabel("mean sum rate [Mbps]")
        a.set_title("(a) planners by regime")
        a.legend(
            fontsize=7, ncol=len(params.planners), loc="upper center", bbox_to_anchor=(0.5, -0.1)
        )
        for i, r in enumerate(d.names):
            sw = d.h[r]
            b.plot(
                sw.values,
                [st["mean_mbps"] for st in sw.stats],
                "o-",
                label=r,
                color=plotting.sweep_colour(i),
            )
        b.set_xlabel("H [m]")
        b.set_ylabel(f"mean sum rate [Mbps] ({params.hover_planner})")
        b.set_title("(b) Fig. 4's altitude curve by regime")
        b.legend(fontsize=7)
        fig.tight_layout()
        note = (
            f"{ctx.scenario.name}: regimes {', '.join(d.names)}; {len(plan.seeds)} seeds per "
            f"planner; H/K sweeps with {params.hover_planner}, {len(plan.extra['sweep_seeds'])} seeds"
        )
        return plotting.savefig(fig, ctx.out_dir, name, note=note)

    def claims(
        self, ctx: StudyContext, params: RobustnessParams, name: str, plan: SweepPlan, table: Table
    ) -> list[Claim]:
        claims = regime_claims(table.data, params, ctx, plan.how)
        for c in claims:
            for r, why in plan.extra["skipped"].items():
                c.reason += f"; regime {r} not run: {why}"
        return claims

    def summary(
        self, ctx: StudyContext, params: RobustnessParams, plan: SweepPlan, table: Table
    ) -> dict[str, float]:
        d: Regimes = table.data
        out: dict[str, float] = {}
        for r in d.names:
            for planner, s in d.planners[r].items():
                out[f"{r}_{planner}_sum_rate_mbps"] = s["mean_sum_rate_mbps"]
                out[f"{r}_{planner}_outage_share"] = s.get("outage_share", float("nan"))
        return out


# ----------------------------------------------------------------------------------------
# Claims: one per result, with the regimes where it holds
# ----------------------------------------------------------------------------------------
def _where(holds: dict[str, bool]) -> tuple[str, str]:
    """``(verdict, reason)`` of a result measured in several regimes."""
    yes = [r for r, ok in holds.items() if ok]
    no = [r for r, ok in holds.items() if not ok]
    if not no:
        return "reproduced", f"holds in every regime ({', '.join(yes)})"
    if not yes:
        return "not reproduced", f"holds in no regime ({', '.join(no)})"
    only = "holds only in " if len(yes) == 1 else "holds in "
    return "partly", f"{only}{', '.join(yes)}; not in {', '.join(no)}"


def regime_claims(
    d: Regimes, params: RobustnessParams, ctx: StudyContext, how: str = ""
) -> list[Claim]:
    claims = []

    def add(
        figure: str, paper: str, per: dict[str, str], holds: dict[str, bool], rule: str
    ) -> None:
        verdict, where = _where(holds)
        claims.append(
            Claim(
                figure=figure,
                paper_claim=paper,
                measured="; ".join(f"{r}: {m}" for r, m in per.items()),
                verdict=verdict,  # type: ignore[arg-type]
                reason=quick_reason(ctx, f"{where}; {rule}"),
            )
        )

    # planners: ppo at least as good as every baseline (sum rate, 1 % tolerance)
    if "ppo" in params.planners and len(params.planners) > 1:
        per, holds = {}, {}
        for r in d.names:
            rates = {p: s["mean_sum_rate_mbps"] for p, s in d.planners[r].items()}
            best_base = max((p for p in rates if p != "ppo"), key=rates.__getitem__)
            outages = {p: s.get("outage_share", 0.0) for p, s in d.planners[r].items()}
            per[r] = (
                ", ".join(f"{p} {v:.1f}" for p, v in rates.items())
                + " Mbps"
                + (
                    "; outage share " + ", ".join(f"{p} {v:.3f}" for p, v in outages.items())
                    if any(v > 0 for v in outages.values())
                    else ""
                )
            )
            holds[r] = rates["ppo"] >= rates[best_base] * 0.99
        add(
            "Planners",
            "the learned trajectory (ppo) gives the highest sum rate",
            per,
            holds,
            f"holds = ppo within 1% of the best baseline or above; ppo = {how}",
        )
    # Fig. 4: best H interior and in the band
    per, holds = {}, {}
    lo, hi = BEST_H_BAND_M
    for r in d.names:
        sw = d.h[r]
        means = [st["mean_mbps"] for st in sw.stats]
        best = sw.values[int(np.nanargmax(means))]
        per[r] = (
            f"sum rate by H {plotting.fmt_list(sw.values, 0)} = {plotting.fmt_list(means, 1)} Mbps, best {best:g} m"
        )
        interior = len(sw.values) >= 3 and best not in (min(sw.values), max(sw.values))
        holds[r] = bool(interior and lo <= best <= hi)
    add(
        "Fig. 4",
        "throughput is non-monotone in H, best near 150 m",
        per,
        holds,
        f"holds = the best H is inside the grid and in [{lo:g}, {hi:g}] m; {params.hover_planner} "
        f"at the scenario's K (reduced grid, v_max not swept)",
    )
    # Fig. 5
    hi_cf, lo_cf = max(params.fronthaul_bps), min(params.fronthaul_bps)
    per, holds, per_b, holds_b = {}, {}, {}, {}
    for r in d.names:
        s = d.alloc[r]
        h = s.get(f"cf{hi_cf / 1e6:g}_qos_heuristic_mean_sum_rate_mbps", float("nan"))
        da = s.get(f"cf{hi_cf / 1e6:g}_dual_ascent_mean_sum_rate_mbps", float("nan"))
        g = 1.0 - h / da if da > 0 else float("nan")
        per[r] = f"heuristic {100 * g:.1f}% below dual ascent at {hi_cf / 1e6:g} Mbps"
        holds[r] = bool(g <= fig5.NEAR_OPTIMAL_GAP)
        bind = s.get(f"cf{lo_cf / 1e6:g}_exact_at_cf_share", 0.0)
        gb = s.get(f"cf{lo_cf / 1e6:g}_dual_ascent_binding_gap_to_exact", float("nan"))
        per_b[r] = (
            f"C_f = {lo_cf / 1e6:g} Mbps binds in {100 * bind:.0f}% of slots; dual ascent "
            f"{100 * gb:.2f}% below exact there"
        )
        holds_b[r] = bool(bind >= fig5.BINDING_MIN and gb >= fig5.POOR_GAP)
    add(
        "Fig. 5a",
        "the QoS heuristic is close to the optimal benchmark (dual ascent) at the largest C_f",
        per,
        holds,
        f"holds = gap <= {100 * fig5.NEAR_OPTIMAL_GAP:g}%; centroid trajectory, "
        f"{params.fig5_seeds} seed(s)",
    )
    add(
        "Fig. 5b",
        "dual ascent performs poorly under a tight fronthaul cap",
        per_b,
        holds_b,
        f"holds = the cap binds in >= {100 * fig5.BINDING_MIN:g}% of slots and dual ascent is "
        f">= {100 * fig5.POOR_GAP:g}% below exact on them",
    )
    # Figs. 6 and 7: trends over feasible slots
    for figure, paper, axis, metric, sign, label in (
        ("Fig. 6", "higher H fluctuates less (after convergence)", d.h, "std_within_mbps", -1, "H"),
        ("Fig. 7", "a smaller K gives a smoother throughput", d.k, "cv_within", +1, "K"),
    ):
        per, holds = {}, {}
        for r in d.names:
            sw = axis[r]
            ys = [st[metric] for st in sw.stats]
            inf = [st["infeasible_share"] for st in sw.stats]
            rho = plotting.spearman(sw.values, ys)
            per[r] = (
                f"{metric} by {label} {plotting.fmt_list(sw.values, 0)} = {plotting.fmt_list(ys, 3)} "
                f"(rho {rho:+.2f}; infeasible share {plotting.fmt_list(inf, 2)})"
            )
            holds[r] = bool(np.isfinite(rho) and sign * rho >= timeseries.TREND_RHO)
        add(
            figure,
            paper,
            per,
            holds,
            f"holds = Spearman |rho| >= {timeseries.TREND_RHO:g} with the right sign, over "
            f"feasible slots of the second half (nan: no feasible slot, left out of rho); "
            f"{params.hover_planner}, "
            f"{params.sweep_seeds} seed(s)",
        )
    return claims


def run_robustness_study(
    scenario: Scenario | str | Path, out_dir: str | Path, **kw: Any
) -> StudyResult:
    """Run the robustness study alone (keyword arguments: the Params plus ``quick``, ...)."""
    return run_standalone("robustness", scenario, out_dir, **{"name": "robustness", **kw})
