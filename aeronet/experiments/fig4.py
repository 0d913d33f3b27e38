"""Fig. 4: mean throughput over a grid of UAV altitude H x maximum speed v_max.

Each cell ``(H, v_max)`` is the scenario with ``uav.altitude_m=H, uav.speed_max_mps=v_max``.
The ``ppo`` planner of a cell is **one policy per cell**: by default the run's main policy
fine-tuned for that exact config on a small budget (``train_iterations``; ``finetune: false``
trains each from scratch instead), through the pipeline's ``policy_for``, which caches; every
policy is trained before any cell is evaluated. Baselines (default ``greedy``) need no
training. Every (cell, planner) is one executor cell holding all the held-out seeds (the same
for every planner); throughput = mean sum rate over slots and seeds [Mbps].

Claims: "non-monotone in H, best near H = 150 m" (the H-curve, averaged over v_max, has an
interior maximum at the grid value nearest 150 m) and "gains from v_max saturate, best v_max
20-30 m/s" (the v-curve, averaged over H: last step's relative gain vs the first step's, argmax).
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, NonNegativeFloat, PositiveFloat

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
from aeronet.experiments.sweep import SweepPlan, SweepPoint, SweepStudy, Table

#: The paper's best altitude and speed range (Section V), compared against, never used to tune.
PAPER_BEST_H_M = 150.0
PAPER_BEST_V_MPS = (20.0, 30.0)
#: "Saturates": the last speed step gains less than this share of the first step's gain.
SATURATION_RATIO = 0.5


class AltitudeSpeedGridStudy(SweepStudy):
    """Type ``altitude_speed_grid``."""

    class Params(StudyParams):
        altitudes_m: tuple[PositiveFloat, ...] = Field(
            (50.0, 100.0, 150.0, 200.0, 250.0), min_length=1
        )
        speeds_mps: tuple[NonNegativeFloat, ...] = Field(
            (5.0, 10.0, 20.0, 30.0, 40.0), min_length=1
        )
        num_seeds: int = Field(8, ge=1, le=10_000)
        planners: tuple[str, ...] = Field(("ppo", "greedy"), min_length=1)
        train_iterations: int = Field(
            8, ge=1, description="PPO budget per cell [iterations]: fine-tune or from scratch"
        )
        finetune: bool = Field(
            True, description="warm-start each cell's policy from the run's main policy"
        )
        train_num_envs: int | None = Field(
            None, ge=1, description="train.num_envs of the cells' policies (None: the run's)"
        )

    @staticmethod
    def check_scenario(params: Params, scenario: Scenario) -> None:
        check_planners(params.planners)
        for key, vals in (("altitudes_m", params.altitudes_m), ("speeds_mps", params.speeds_mps)):
            if len(set(vals)) != len(vals) or list(vals) != sorted(vals):
                raise ValueError(f"{key} must be strictly increasing, got {list(vals)}")

    # -- sweep -> cells (default: one per grid point and planner, all seeds) -> table -> ...
    def sweep(self, ctx: StudyContext, params: Params, name: str) -> SweepPlan:
        hs, vs = ctx.grid(params.altitudes_m), ctx.grid(params.speeds_mps)
        grid = list(itertools.product(range(len(hs)), range(len(vs))))
        variants = {
            (i, j): ctx.variant(
                [f"uav.altitude_m={hs[i]}", f"uav.speed_max_mps={vs[j]}"], params.train_num_envs
            )
            for i, j in grid
        }
        how, iters = self.train_cells(ctx, params, name, variants)
        points = [
            SweepPoint(
                {"altitude_m": hs[i], "speed_max_mps": vs[j], "planner": p},
                variant,
                p,
                how[i, j] if p == "ppo" else {},
            )
            for (i, j), variant in variants.items()
            for p in params.planners
        ]
        return SweepPlan(
            points,
            ctx.seeds(params.num_seeds),
            self.describe(ctx, params, iters),
            {"hs": hs, "vs": vs, "iters": iters},
        )

    def table(
        self,
        ctx: StudyContext,
        params: Params,
        name: str,
        plan: SweepPlan,
        results: list[dict[str, Any]],
    ) -> Table:
        hs, vs, iters = plan.extra["hs"], plan.extra["vs"], plan.extra["iters"]
        mean = {p: np.full((len(hs), len(vs)), np.nan) for p in params.planners}
        rows: list[dict[str, Any]] = []
        for res in results:
            k, s = res["key"], res["summary"]
            i, j = hs.index(k["altitude_m"]), vs.index(k["speed_max_mps"])
            mean[k["planner"]][i, j] = s["mean_sum_rate_mbps"]
            rows.append(
                {
                    "altitude_m": hs[i],
                    "speed_max_mps": vs[j],
                    "planner": k["planner"],
                    "mean_sum_rate_mbps": s["mean_sum_rate_mbps"],
                    # temporal std of the seed-averaged curve (a cell holds all seeds)
                    "std_over_slots_mbps": float(np.std(res["series"]["sum_rate_mbps"])),
                    "qos_satisfaction": s["qos_satisfaction"],
                    "jain": s["jain"],
                    "infeasible_share": s["infeasible_share"],
                    "mean_reward": s["mean_reward"],
                    "train_iterations": iters if k["planner"] == "ppo" else "",
                    "num_seeds": len(plan.seeds),
                }
            )
        for i, j in itertools.product(range(len(hs)), range(len(vs))):
            ctx.log(
                f"{name}: H={hs[i]:g} m v={vs[j]:g} m/s: "
                + ", ".join(f"{p} {mean[p][i, j]:.1f} Mbps" for p in params.planners)
            )
        return Table(mean, {"grid": rows})

    def figure(
        self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan, table: Table
    ) -> list[Path]:
        note = (
            f"{ctx.scenario.name}: {len(plan.seeds)} held-out seeds x "
            f"{ctx.eval_scenario(ctx.scenario).world.horizon_slots} slots per cell"
            + (f"; ppo = {plan.how}" if "ppo" in params.planners else "")
        )
        return plot_grid(plan.extra["hs"], plan.extra["vs"], table.data, ctx.out_dir, name, note)

    def claims(
        self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan, table: Table
    ) -> list[Claim]:
        hs, vs = plan.extra["hs"], plan.extra["vs"]
        return grid_claims(hs, vs, table.data, params.planners, ctx, plan.how)

    def summary(
        self, ctx: StudyContext, params: Params, plan: SweepPlan, table: Table
    ) -> dict[str, float]:
        hs, vs, mean = plan.extra["hs"], plan.extra["vs"], table.data
        summary: dict[str, float] = {}
        for p in params.planners:
            i, j = np.unravel_index(np.nanargmax(mean[p]), mean[p].shape)
            summary.update(
                {
                    f"{p}_best_altitude_m": float(hs[i]),
                    f"{p}_best_speed_mps": float(vs[j]),
                    f"{p}_best_mean_sum_rate_mbps": float(mean[p][i, j]),
                    f"{p}_grid_mean_sum_rate_mbps": float(np.nanmean(mean[p])),
                }
            )
        if "ppo" in params.planners:
            summary["ppo_train_iterations_per_cell"] = float(plan.extra["iters"] or 0)
            summary["ppo_finetuned"] = float(params.finetune)
        return summary

    @staticmethod
    def train_cells(
        ctx: StudyContext,
        params: Params,
        name: str,
        variants: dict[tuple[int, int], Scenario],
    ) -> tuple[dict[tuple[int, int], dict[str, Any]], int | None]:
        """Train (or reuse) every cell's ``ppo`` policy in this process, before any cell is
        evaluated: ``({cell: planner_params}, iterations per cell)``. Fine-tuned from the run's
        main policy (H and v_max do not change the observation), or from scratch; a quick run
        reuses the main policy as is."""
        if "ppo" not in params.planners:
            return {}, None
        if ctx.quick and params.finetune:  # smoke runs: the main (quick) policy everywhere
            path = ctx.policy(ctx.scenario)
            return {c: {"policy_path": str(path)} for c in variants}, 0
        iters = ctx.iterations(params.train_iterations)
        parent = ctx.policy(ctx.scenario) if params.finetune else None
        ctx.prefetch_policies([(v, params.train_iterations, parent) for v in variants.values()])
        how = {}
        for n, (c, variant) in enumerate(variants.items(), 1):
            ctx.log(f"{name}: ppo policy {n}/{len(variants)} ({iters} iterations)")
            how[c] = {"policy_path": str(ctx.policy(variant, iters, init_from=parent))}
        return how, iters

    @staticmethod
    def describe(ctx: StudyContext, params: Params, iters: int | None) -> str:
        """How the grid's ``ppo`` planner was obtained (figure note and claim reason)."""
        if not params.finetune:
            return f"one policy per cell, trained from scratch for {iters} PPO iterations"
        if not iters:
            return "the run's main policy in every cell (quick run: no fine-tuning)"
        return (
            f"one policy per cell, the run's main policy (H = {ctx.scenario.uav.altitude_m:g} m, "
            f"v_max = {ctx.scenario.uav.speed_max_mps:g} m/s) fine-tuned for {iters} PPO "
            "iterations"
        )


def per_seed_throughput_mbps(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """``(S,)`` mean over live slots of the sum rate of each seed [Mbps]."""
    total = arrays["rate_bps"].astype(np.float64).sum(-1)  # (S,N)
    alive = arrays["alive"].astype(bool)
    return (total * alive).sum(1) / np.maximum(alive.sum(1), 1) / 1e6


# ----------------------------------------------------------------------------------------
# Claims (pure numpy)
# ----------------------------------------------------------------------------------------
def altitude_shape(hs: list[float], curve: np.ndarray) -> dict[str, Any]:
    """Argmax of an H-curve, whether it is interior, whether it is the grid point nearest 150 m."""
    k = int(np.nanargmax(curve))
    nearest = int(np.argmin(np.abs(np.asarray(hs, float) - PAPER_BEST_H_M)))
    return {"best": float(hs[k]), "interior": 0 < k < len(hs) - 1, "at_paper": k == nearest}


def speed_shape(vs: list[float], curve: np.ndarray) -> dict[str, Any]:
    """Relative gain of the first and last v_max steps, saturation, argmax."""
    k = int(np.nanargmax(curve))
    if len(vs) < 2:
        return {"best": float(vs[k]), "first": np.nan, "last": np.nan, "saturates": False}
    first = (curve[1] - curve[0]) / max(abs(curve[0]), 1e-9)
    last = (curve[-1] - curve[-2]) / max(abs(curve[-2]), 1e-9)
    saturates = bool(first > 0 and last < SATURATION_RATIO * first)
    return {
        "best": float(vs[k]),
        "first": float(first),
        "last": float(last),
        "saturates": saturates,
    }


def grid_claims(
    hs: list[float],
    vs: list[float],
    mean: dict[str, np.ndarray],
    planners: tuple[str, ...],
    ctx: StudyContext,
    ppo_how: str = "",
) -> list[Claim]:
    """The verdicts follow the first planner (the paper's scheme); the others are reported.
    ``ppo_how``: how the grid's ppo policies were obtained (quoted in the first reason)."""
    h_shape = {p: altitude_shape(hs, np.nanmean(mean[p], 1)) for p in planners}
    v_shape = {p: speed_shape(vs, np.nanmean(mean[p], 0)) for p in planners}
    main = planners[0]
    h, v = h_shape[main], v_shape[main]
    walk = ctx.scenario.users.mobility.params.get("speed_max_mps", "?")
    short_h = len(hs) < 3
    in_range = PAPER_BEST_V_MPS[0] <= v["best"] <= PAPER_BEST_V_MPS[1]
    return [
        Claim(
            figure="Fig. 4",
            paper_claim=f"throughput is non-monotone in H, best near H = {PAPER_BEST_H_M:g} m",
            measured="; ".join(
                f"{p}: best H = {s['best']:g} m "
                f"({'interior' if s['interior'] else 'at the grid edge'}), "
                f"mean over v_max by H [Mbps] = {plotting.fmt_list(np.nanmean(mean[p], 1))}"
                for p, s in h_shape.items()
            ),
            verdict=verdict_of(h["interior"] and h["at_paper"], h["interior"]),
            reason=quick_reason(
                ctx,
                ("fewer than 3 altitudes: no interior maximum possible; " if short_h else "")
                + f"verdict on {main}; the best H depends on the city's building heights "
                "(the paper says so too)"
                + (f"; ppo = {ppo_how}" if ppo_how and "ppo" in planners else ""),
            ),
        ),
        Claim(
            figure="Fig. 4",
            paper_claim="gains from v_max saturate (best v_max 20-30 m/s)",
            measured="; ".join(
                f"{p}: gain of the first v_max step {100 * s['first']:+.1f}%, of the last "
                f"{100 * s['last']:+.1f}%, best v_max = {s['best']:g} m/s"
                for p, s in v_shape.items()
            ),
            verdict=verdict_of(v["saturates"] and in_range, v["saturates"] or in_range),
            reason=quick_reason(
                ctx,
                f"saturates = last step gains < {SATURATION_RATIO:g}x the first step's; "
                f"verdict on {main}; users walk at <= {walk} m/s, so little UAV speed is needed "
                "to follow them",
            ),
        ),
    ]


# ----------------------------------------------------------------------------------------
# Figure
# ----------------------------------------------------------------------------------------
def plot_grid(
    hs: list[float],
    vs: list[float],
    mean: dict[str, np.ndarray],
    out_dir: Path,
    name: str,
    note: str | None = None,
) -> list[Path]:
    """Top: heatmaps (one per planner, shared colour scale); bottom: throughput vs v_max, one
    line per altitude (the paper's Fig. 4 form)."""
    plt = plotting.pyplot()
    planners = list(mean)
    n = len(planners)
    fig, axes = plt.subplots(2, n, figsize=(4.6 * n, 7.6), squeeze=False)
    finite = np.concatenate([m[np.isfinite(m)] for m in mean.values()])
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    for c, p in enumerate(planners):
        ax = axes[0, c]
        im = ax.imshow(mean[p], origin="lower", aspect="auto", cmap="viridis", vmin=lo, vmax=hi)
        for (i, j), val in np.ndenumerate(mean[p]):
            if np.isfinite(val):
                white = val < lo + 0.6 * (hi - lo)
                ax.text(
                    j,
                    i,
                    f"{val:.0f}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="w" if white else "k",
                )
        ax.set_xticks(range(len(vs)), [f"{v:g}" for v in vs])
        ax.set_yticks(range(len(hs)), [f"{h:g}" for h in hs])
        ax.set_xlabel("$v_{max}$ [m/s]")
        ax.set_ylabel("altitude H [m]")
        ax.set_title(f"{p}: mean sum rate [Mbps]")
        ax.grid(False)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="Mbps")
        ax = axes[1, c]
        for i, h in enumerate(hs):
            ax.plot(
                vs,
                mean[p][i],
                marker="o",
                ms=4,
                color=plotting.sweep_colour(i),
                label=f"H = {h:g} m",
            )
        ax.set_xlabel("$v_{max}$ [m/s]")
        ax.set_ylabel("average throughput [Mbps]")
        ax.set_title(f"{p}: throughput vs $v_{{max}}$")
        ax.legend()
    fig.suptitle("Average throughput vs UAV altitude and maximum speed")
    fig.tight_layout()
    return plotting.savefig(fig, out_dir, name, note=note)


def run_grid_study(scenario: Scenario | str | Path, out_dir: str | Path, **kw: Any) -> StudyResult:
    """Run Fig. 4 alone (keyword arguments: the Params plus ``quick``, ``policy_for``, ...)."""
    return run_standalone("altitude_speed_grid", scenario, out_dir, **{"name": "fig4", **kw})
