"""Fig. 7: mean throughput vs time for several user counts K (H = 100 m).

The time-series sweep of :mod:`.timeseries` (shared with Fig. 6) over ``users.num_users``: the
scenario's groups are kept (3 groups of 4 in the paper scenario), the extra users are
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
from aeronet.experiments.studies import StudyContext, StudyResult, run_standalone
from aeronet.experiments.timeseries import (
    TimeseriesParams,
    TimeseriesStudy,
    Trend,
    check_group_members,
)


class UsersTimeseriesStudy(TimeseriesStudy):
    """Type ``users_timeseries``."""

    key, column, label, unit, short = "users.num_users", "num_users", "number of users K", "", "K"
    metric, metric_label = "cv_within", "within-episode CV (std / mean)"
    trend = Trend(
        "Fig. 7",
        "a smaller K gives a smoother throughput over time",
        "cv_within",
        +1,
        "K",
        also="std_within_mbps",
    )

    class Params(TimeseriesParams):
        num_users: tuple[PositiveInt, ...] = Field((20, 30, 40, 50), min_length=1)
        altitude_m: float = Field(100.0, gt=0, description="H [m]")

    @staticmethod
    def check_scenario(params: Params, scenario: Scenario) -> None:
        check_group_members(params, scenario, list(params.num_users))

    def fixed(self, params: Params) -> str:
        return f"H = {params.altitude_m:g} m"

    def title(self, params: Params) -> str:
        return f"throughput vs time for different numbers of users (H = {params.altitude_m:g} m)"

    def points(
        self, ctx: StudyContext, params: Params, name: str
    ) -> tuple[list[float], list[Scenario], list[dict[str, Any]], str]:
        fixed = [f"uav.altitude_m={params.altitude_m}"]
        values = ctx.grid(params.num_users)
        variants = [
            ctx.variant([*fixed, f"users.num_users={k}"], params.train_num_envs) for k in values
        ]
        pparams: list[dict[str, Any]] = []
        if params.planner == "ppo":
            ctx.prefetch_policies([(v, params.train_iterations, None) for v in variants])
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
        return values, variants, pparams, how


def run_users_timeseries_study(
    scenario: Scenario | str | Path, out_dir: str | Path, **kw: Any
) -> StudyResult:
    """Run Fig. 7 alone (keyword arguments: the Params plus ``quick``, ``policy_for``, ...)."""
    return run_standalone("users_timeseries", scenario, out_dir, **{"name": "fig7", **kw})
