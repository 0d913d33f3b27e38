"""Fig. 7: mean throughput vs time for several user counts K (H = 100 m).

The same sweep as Fig. 6 (:func:`aeronet.experiments.fig6.run_sweep`) over ``users.num_users``:
the scenario's groups are kept (3 groups of 4 in the paper scenario), the extra users are
individuals. Each K has its own ``ppo`` policy trained from scratch (the observation has 2K user
coordinates, so no policy can be warm-started from another K), all trained before the
evaluation cells (one per K and seed) run; the K of Fig. 6 shares its policy with Fig. 6's base.

Claim "smaller K is smoother": Spearman rank correlation of K with the within-episode
coefficient of variation (std / mean) of the throughput after convergence; CV rather than std
because the sum rate's level itself changes with K.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field, PositiveInt

from aeronet.config import Scenario
from aeronet.experiments import plotting
from aeronet.experiments.fig6 import (
    TimeseriesParams,
    plot_timeseries,
    run_sweep,
    sweep_note,
    sweep_rows,
    sweep_summary,
    trend_claim,
)
from aeronet.experiments.studies import (
    Study,
    StudyContext,
    StudyResult,
    check_planners,
    run_standalone,
)


class UsersTimeseriesStudy(Study):
    """Type ``users_timeseries``."""

    class Params(TimeseriesParams):
        num_users: tuple[PositiveInt, ...] = Field((20, 30, 40, 50), min_length=1)
        altitude_m: float = Field(100.0, gt=0, description="H [m]")

    @staticmethod
    def check_scenario(params: Params, scenario: Scenario) -> None:
        check_planners([params.planner])
        u = scenario.users
        low = [k for k in params.num_users if k < u.num_groups * u.group_size]
        if low:
            raise ValueError(
                f"num_users {low} are fewer than the scenario's group members "
                f"({u.num_groups} x {u.group_size})"
            )

    def run(self, ctx: StudyContext, params: Params, name: str = "fig7") -> StudyResult:
        fixed = [f"uav.altitude_m={params.altitude_m}"]
        values = ctx.grid(params.num_users)
        variants = [
            ctx.variant([*fixed, f"users.num_users={k}"], params.train_num_envs) for k in values
        ]
        pparams: list[dict[str, Any]] = []
        for n, variant in enumerate(variants, 1):  # every policy before any evaluation
            if params.planner == "ppo":
                ctx.log(f"{name}: ppo policy {n}/{len(variants)} (K = {values[n - 1]})")
            pparams.append(ctx.planner(params.planner, variant, params.train_iterations)[1])
        how = (
            f"one policy per K, trained from scratch for "
            f"{ctx.iterations(params.train_iterations)} PPO iterations"
            if params.planner == "ppo"
            else ""
        )
        sweep = run_sweep(ctx, name, "users.num_users", values, variants, pparams, params)
        slots, rows = sweep_rows(sweep, "num_users")
        csvs = [
            plotting.write_csv(ctx.tables / f"{name}_timeseries.csv", slots),
            plotting.write_csv(ctx.tables / f"{name}_summary.csv", rows),
        ]
        note = sweep_note(ctx, params, f"H = {params.altitude_m:g} m", how)
        figs = plot_timeseries(
            sweep,
            "number of users K",
            "",
            "cv_within",
            "within-episode CV (std / mean)",
            ctx.out_dir,
            name,
            f"throughput vs time for different numbers of users (H = {params.altitude_m:g} m)",
            note,
            smooth_slots=params.smooth_slots,
        )
        claims = [
            trend_claim(
                "Fig. 7",
                "a smaller K gives a smoother throughput over time",
                sweep,
                "cv_within",
                +1,
                "K",
                ctx,
                also="std_within_mbps",
            ),
        ]
        if how:
            claims[0].reason += f"; ppo = {how}"
        return StudyResult(name, figs, csvs, claims, sweep_summary(sweep, "K"))


def run_users_timeseries_study(
    scenario: Scenario | str | Path, out_dir: str | Path, **kw: Any
) -> StudyResult:
    """Run Fig. 7 alone (keyword arguments: the Params plus ``quick``, ``policy_for``, ...)."""
    return run_standalone("users_timeseries", scenario, out_dir, **{"name": "fig7", **kw})
