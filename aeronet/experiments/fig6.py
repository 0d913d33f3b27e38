"""Fig. 6: mean throughput vs time for several UAV altitudes (K = 20).

The sweep, its cells, tables, figure and trend claim are the time-series framework's
(:mod:`.timeseries`, shared with Fig. 7); this module holds what is Fig. 6's own: the
altitudes, how their policies are trained, and the "too high H loses throughput" claim.

For each swept value the scenario variant gets its own ``ppo`` policy, all trained before any
evaluation: Fig. 6 trains one K-user policy from scratch (``train_iterations``, at the
scenario's altitude: the same config, hence the same cached policy, as Fig. 7's point of that K)
and fine-tunes it for ``finetune_iterations`` at each altitude (H does not change the
observation); Fig. 7 trains each K from scratch (the observation has 2K user coordinates).
Every value is then evaluated on the same held-out seeds, one executor cell per value with its
seeds batched, returning each episode's own series (needed for its within-episode std). The
curve is the sum rate per slot averaged over seeds [Mbps]. "After convergence" is the last
``1 - settle_fraction`` of the episode (default: the second half); there we measure each
episode's temporal std and coefficient of variation (CV = std / mean), averaged over seeds,
and the mean throughput.

Claims: "higher H fluctuates less" (Spearman rank correlation of H with the within-episode std)
and "too high H loses throughput" (the highest H below the best altitude's mean throughput).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, PositiveFloat

from aeronet.config import Scenario
from aeronet.experiments import plotting
from aeronet.experiments.studies import (
    Claim,
    StudyContext,
    StudyResult,
    check_planners,
    quick_reason,
    run_standalone,
    verdict_of,
)
from aeronet.experiments.timeseries import (
    Sweep,
    TimeseriesParams,
    TimeseriesStudy,
    Trend,
)

#: Relative throughput loss of the highest H vs the best H that counts as "loses throughput".
LOSS_MIN = 0.01


class AltitudeTimeseriesStudy(TimeseriesStudy):
    """Type ``altitude_timeseries``."""

    key, column, label, unit, short = "uav.altitude_m", "altitude_m", "H", " m", "H"
    metric, metric_label = "std_within_mbps", "within-episode std [Mbps]"
    trend = Trend(
        "Fig. 6",
        "higher H fluctuates less (after convergence)",
        "std_within_mbps",
        -1,
        "H [m]",
        also="cv_within",
    )

    class Params(TimeseriesParams):
        altitudes_m: tuple[PositiveFloat, ...] = Field(
            (60.0, 100.0, 150.0, 200.0, 300.0), min_length=1
        )
        num_users: int = Field(20, ge=1, description="K (groups as in the scenario)")
        finetune_iterations: int | None = Field(
            8,
            ge=1,
            description="ppo: every altitude fine-tunes one K-user policy trained from scratch "
            "(train_iterations) at the scenario's altitude for this many iterations; None: "
            "every altitude from scratch",
        )

    @staticmethod
    def check_scenario(params: Params, scenario: Scenario) -> None:
        check_planners([params.planner])
        u = scenario.users
        if u.num_groups * u.group_size > params.num_users:
            raise ValueError(
                f"num_users = {params.num_users} is fewer than the scenario's group members "
                f"({u.num_groups} x {u.group_size})"
            )

    def fixed(self, params: Params) -> str:
        return f"K = {params.num_users}"

    def title(self, params: Params) -> str:
        return f"throughput vs time for different altitudes (K = {params.num_users})"

    def points(
        self, ctx: StudyContext, params: Params, name: str
    ) -> tuple[list[float], list[Scenario], list[dict[str, Any]], str]:
        fixed = [f"users.num_users={params.num_users}"]
        values = ctx.grid(params.altitudes_m)
        variants = [
            ctx.variant([*fixed, f"uav.altitude_m={v}"], params.train_num_envs) for v in values
        ]
        pparams, how = self.policies(ctx, params, name, variants, fixed)
        return values, variants, pparams, how

    def extra_claims(self, ctx: StudyContext, sweep: Sweep) -> list[Claim]:
        return [height_loss_claim(sweep, ctx)]

    @staticmethod
    def policies(
        ctx: StudyContext,
        params: Params,
        name: str,
        variants: list[Scenario],
        fixed: list[str],
    ) -> tuple[list[dict[str, Any]], str]:
        """Each altitude's planner params (policies trained here, before any cell runs) and
        how the ``ppo`` policies were obtained ("" for a baseline planner)."""
        if params.planner != "ppo":
            return [{} for _ in variants], ""
        scratch = ctx.iterations(params.train_iterations)
        if params.finetune_iterations is None:
            ctx.prefetch_policies([(v, params.train_iterations, None) for v in variants])
            paths = [ctx.policy(v, params.train_iterations) for v in variants]
            return [{"policy_path": str(p)} for p in paths], (
                f"one policy per altitude, trained from scratch for {scratch} PPO iterations"
            )
        ctx.log(f"{name}: ppo base policy for K = {params.num_users} ({scratch} iterations)")
        base = ctx.policy(ctx.variant(fixed, params.train_num_envs), params.train_iterations)
        where = f"K = {params.num_users}, H = {ctx.scenario.uav.altitude_m:g} m"
        if ctx.quick:  # smoke runs: the base policy at every altitude
            return [{"policy_path": str(base)} for _ in variants], (
                f"one policy ({where}, {scratch} iterations from scratch) at every altitude "
                "(quick run: no fine-tuning)"
            )
        tune = ctx.iterations(params.finetune_iterations)
        ctx.prefetch_policies([(v, params.finetune_iterations, base) for v in variants])
        out = []
        for n, variant in enumerate(variants, 1):
            ctx.log(f"{name}: ppo fine-tune {n}/{len(variants)} ({tune} iterations)")
            out.append({"policy_path": str(ctx.policy(variant, tune, init_from=base))})
        return out, (
            f"one policy per altitude: a policy trained from scratch ({where}, {scratch} PPO "
            f"iterations) fine-tuned for {tune} iterations at each altitude"
        )


def height_loss_claim(sweep: Sweep, ctx: StudyContext) -> Claim:
    means = np.asarray([st["mean_mbps"] for st in sweep.stats])
    best = int(np.nanargmax(means))
    loss = float((means[best] - means[-1]) / max(means[best], 1e-12))
    return Claim(
        figure="Fig. 6",
        paper_claim="too high an altitude loses throughput",
        measured=(
            f"mean throughput after convergence by H = {plotting.fmt_list(means)} Mbps; best at "
            f"H = {sweep.values[best]:g} m, highest H = {sweep.values[-1]:g} m is "
            f"{100 * loss:.1f}% below it"
        ),
        verdict=verdict_of(loss >= LOSS_MIN, loss > 0),
        reason=quick_reason(
            ctx, f"loses = the highest H is >= {100 * LOSS_MIN:g}% below the best H"
        ),
    )


def run_altitude_timeseries_study(
    scenario: Scenario | str | Path, out_dir: str | Path, **kw: Any
) -> StudyResult:
    """Run Fig. 6 alone (keyword arguments: the Params plus ``quick``, ``policy_for``, ...)."""
    return run_standalone("altitude_timeseries", scenario, out_dir, **{"name": "fig6", **kw})
