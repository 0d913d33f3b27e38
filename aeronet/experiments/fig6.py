"""Fig. 6: mean throughput vs time for several UAV altitudes (K = 20), and the machinery shared
with Fig. 7 (:mod:`.fig7`): a sweep of one scenario key, a throughput time series per value.

For each swept value the scenario variant gets its own ``ppo`` policy, all trained before any
evaluation: Fig. 6 trains one K-user policy from scratch (``train_iterations``, at the
scenario's altitude: the same config, hence the same cached policy, as Fig. 7's point of that K)
and fine-tunes it for ``finetune_iterations`` at each altitude (H does not change the
observation); Fig. 7 trains each K from scratch (the observation has 2K user coordinates).
Every value is then evaluated on the same held-out seeds, one executor cell per value and seed
(each episode's own series is needed for its within-episode std). The curve is the sum rate per slot averaged over seeds
[Mbps]. "After convergence" is the last ``1 - settle_fraction`` of the episode (default: the
second half); there we measure each episode's temporal std and coefficient of variation
(CV = std / mean), averaged over seeds, and the mean throughput.

Claims: "higher H fluctuates less" (Spearman rank correlation of H with the within-episode std)
and "too high H loses throughput" (the highest H below the best altitude's mean throughput).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, PositiveFloat

from aeronet.config import Scenario
from aeronet.experiments import plotting
from aeronet.experiments.studies import (
    Claim,
    Study,
    StudyContext,
    StudyParams,
    StudyResult,
    check_planners,
    quick_reason,
    run_standalone,
    verdict_of,
)

#: |Spearman rho| from which a trend over the sweep counts as established (partly: right sign).
TREND_RHO = 0.7
#: Relative throughput loss of the highest H vs the best H that counts as "loses throughput".
LOSS_MIN = 0.01


@dataclass
class Sweep:
    """A swept key's time series: ``series[i]`` is ``(S, N)`` sum rate [Mbps] of value i."""

    key: str
    values: list[float]
    series: list[np.ndarray]
    dt_s: float
    settle_fraction: float
    stats: list[dict[str, float]]


class TimeseriesParams(StudyParams):
    """Params common to the time-series sweeps."""

    num_seeds: int = Field(8, ge=1, le=10_000)
    planner: str = "ppo"
    train_iterations: int = Field(
        60, ge=1, description="PPO budget of a policy trained from scratch [iterations]"
    )
    train_num_envs: int | None = Field(
        None, ge=1, description="train.num_envs of the sweep's policies (None: the run's)"
    )
    settle_fraction: float = Field(0.5, ge=0, lt=1, description="share of the episode ignored")
    smooth_slots: int = Field(
        10, ge=1, le=1000, description="moving-average window of the plotted curves (figure only)"
    )


# ----------------------------------------------------------------------------------------
# The shared sweep
# ----------------------------------------------------------------------------------------
def settled(series: np.ndarray, settle_fraction: float) -> np.ndarray:
    """The slots of ``(S, N)`` after convergence (the last ``1 - settle_fraction``, >= 1 slot)."""
    n = series.shape[1]
    return series[:, min(int(np.floor(settle_fraction * n)), n - 1) :]


def series_stats(series: np.ndarray, settle_fraction: float) -> dict[str, float]:
    """Statistics of ``(S, N)`` per-seed throughput [Mbps] over the settled window."""
    w = settled(series, settle_fraction)
    curve = np.nanmean(w, 0)
    per_mean = np.nanmean(w, 1)
    per_std = np.nanstd(w, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cv = np.where(per_mean > 0, per_std / per_mean, np.nan)
    return {
        "mean_mbps": float(np.nanmean(curve)),
        "std_within_mbps": float(np.nanmean(per_std)),
        "cv_within": float(np.nanmean(cv)),
        "std_curve_mbps": float(np.nanstd(curve)),
        "cv_curve": float(np.nanstd(curve) / max(np.nanmean(curve), 1e-12)),
        "window_slots": float(w.shape[1]),
    }


def run_sweep(
    ctx: StudyContext,
    name: str,
    key: str,
    values: list[float],
    variants: list[Scenario],
    planner_params: list[dict[str, Any]],
    params: TimeseriesParams,
) -> Sweep:
    """Evaluate ``params.planner`` on every ``variants[i]`` (``key = values[i]``) with
    ``planner_params[i]`` (policies already trained): one executor cell per value and seed, so
    that each episode's own time series (and its within-episode std) is kept."""
    seeds = ctx.seeds(params.num_seeds)
    spec = ctx.planner_spec(params.planner)
    cells = [
        ctx.cell(name, {"value": v, "seed": s}, variant, spec, pp, [s])
        for v, variant, pp in zip(values, variants, planner_params)
        for s in seeds
    ]
    results = ctx.run_cells(name, cells)
    series, stats = [], []
    for i, v in enumerate(values):
        rows = results[i * len(seeds) : (i + 1) * len(seeds)]
        total = np.asarray([r["series"]["sum_rate_mbps"] for r in rows], float)  # (S,N)
        infeasible = 1.0 - np.asarray([r["series"]["feasible"] for r in rows], float)
        series.append(total)
        stats.append(series_stats(total, params.settle_fraction))
        stats[-1]["infeasible_share"] = float(
            np.nanmean(settled(infeasible, params.settle_fraction))
        )
        ctx.log(
            f"{name}: {key}={v:g}: mean {stats[-1]['mean_mbps']:.1f} Mbps, "
            f"std {stats[-1]['std_within_mbps']:.2f} Mbps, CV {stats[-1]['cv_within']:.3f}"
        )
    return Sweep(key, list(values), series, ctx.scenario.world.dt_s, params.settle_fraction, stats)


def sweep_rows(sweep: Sweep, column: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per-slot rows (seed-averaged curve) and per-value summary rows."""
    slots = []
    for v, s in zip(sweep.values, sweep.series):
        curve = np.nanmean(s, 0)
        for t, y in enumerate(curve):
            slots.append(
                {column: v, "slot": t + 1, "time_s": (t + 1) * sweep.dt_s, "mean_sum_rate_mbps": y}
            )
    summary = [
        {column: v, **st, "num_seeds": sweep.series[0].shape[0]}
        for v, st in zip(sweep.values, sweep.stats)
    ]
    return slots, summary


def plot_timeseries(
    sweep: Sweep,
    label: str,
    unit: str,
    metric: str,
    metric_label: str,
    out_dir: Path,
    name: str,
    title: str,
    note: str | None = None,
    smooth_slots: int = 1,
) -> list[Path]:
    """(a) Mean throughput vs time, one line per swept value (settled window shaded): bold a
    ``smooth_slots`` moving average, faint the raw per-slot mean (5 raw lines are unreadable);
    (b) the fluctuation ``metric`` and the settled mean throughput vs the swept value.
    The statistics are always computed on the raw per-slot values."""
    plt = plotting.pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10.5, 3.9), gridspec_kw={"width_ratios": [1.6, 1]})
    n = sweep.series[0].shape[1]
    t = sweep.dt_s * np.arange(1, n + 1)
    w = max(1, min(smooth_slots, n))
    for i, (v, s) in enumerate(zip(sweep.values, sweep.series)):
        c, y = plotting.sweep_colour(i), np.nanmean(s, 0)
        if w > 1:
            a.plot(t, y, color=c, lw=0.6, alpha=0.3)
            y = np.convolve(np.nan_to_num(y), np.ones(w) / w, mode="valid")
        a.plot(t[w - 1 :], y, color=c, lw=1.6, label=f"{label} = {v:g}{unit}")
    a.axvspan(
        t[min(int(np.floor(sweep.settle_fraction * n)), n - 1)],
        t[-1],
        color="0.9",
        zorder=0,
        label="after convergence",
    )
    a.set_xlabel("time [s]")
    a.set_ylabel("average throughput [Mbps]" + (f" ({w}-slot moving mean)" if w > 1 else ""))
    a.set_title(f"(a) {title}")
    a.legend(fontsize=7)
    x = np.asarray(sweep.values, float)
    b.plot(x, [st[metric] for st in sweep.stats], "o-", color="#D55E00", label=metric_label)
    b.set_xlabel(f"{label} [{unit.strip()}]" if unit.strip() else label)
    b.set_ylabel(metric_label, color="#D55E00")
    b2 = b.twinx()
    b2.plot(
        x, [st["mean_mbps"] for st in sweep.stats], "s--", color="#0072B2", label="mean throughput"
    )
    b2.set_ylabel("mean throughput after convergence [Mbps]", color="#0072B2")
    b2.grid(False)
    b.set_title("(b) fluctuation and level after convergence")
    fig.tight_layout()
    return plotting.savefig(fig, out_dir, name, note=note)


def trend_claim(
    figure: str,
    paper_claim: str,
    sweep: Sweep,
    metric: str,
    sign: int,
    label: str,
    ctx: StudyContext,
    also: str | None = None,
) -> Claim:
    """A monotone-trend claim: ``sign * rho(value, metric) >= TREND_RHO`` -> reproduced.
    ``also``: a second fluctuation metric reported beside it (not in the verdict)."""

    def trend(m: str) -> tuple[list[float], float]:
        ys = [st[m] for st in sweep.stats]
        return ys, plotting.spearman(sweep.values, ys)

    ys, rho = trend(metric)
    ok = np.isfinite(rho)
    measured = (
        f"{metric} by {label} ({plotting.fmt_list(sweep.values, 0)}) = "
        f"{plotting.fmt_list(ys, 3)}, Spearman rho = {rho:+.2f}"
    )
    if also:
        ys2, rho2 = trend(also)
        measured += f"; {also} = {plotting.fmt_list(ys2, 3)}, rho = {rho2:+.2f}"
    return Claim(
        figure=figure,
        paper_claim=paper_claim,
        measured=measured,
        verdict=verdict_of(bool(ok and sign * rho >= TREND_RHO), bool(ok and sign * rho > 0)),
        reason=quick_reason(
            ctx,
            (
                f"trend = |rho| >= {TREND_RHO:g} with the right sign (partly: right sign only) "
                f"on {metric}; window = last {100 * (1 - sweep.settle_fraction):.0f}% of the "
                "episode (QoS-infeasible slot shares per value: the summary CSV)"
            )
            + ("" if len(sweep.values) >= 3 else "; fewer than 3 values"),
        ),
    )


# ----------------------------------------------------------------------------------------
# Fig. 6
# ----------------------------------------------------------------------------------------
class AltitudeTimeseriesStudy(Study):
    """Type ``altitude_timeseries``."""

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

    def run(self, ctx: StudyContext, params: Params, name: str = "fig6") -> StudyResult:
        fixed = [f"users.num_users={params.num_users}"]
        values = ctx.grid(params.altitudes_m)
        variants = [
            ctx.variant([*fixed, f"uav.altitude_m={v}"], params.train_num_envs) for v in values
        ]
        pparams, how = self.policies(ctx, params, name, variants, fixed)
        sweep = run_sweep(ctx, name, "uav.altitude_m", values, variants, pparams, params)
        slots, rows = sweep_rows(sweep, "altitude_m")
        csvs = [
            plotting.write_csv(ctx.tables / f"{name}_timeseries.csv", slots),
            plotting.write_csv(ctx.tables / f"{name}_summary.csv", rows),
        ]
        note = sweep_note(ctx, params, f"K = {params.num_users}", how)
        figs = plot_timeseries(
            sweep,
            "H",
            " m",
            "std_within_mbps",
            "within-episode std [Mbps]",
            ctx.out_dir,
            name,
            f"throughput vs time for different altitudes (K = {params.num_users})",
            note,
            smooth_slots=params.smooth_slots,
        )
        claims = [
            trend_claim(
                "Fig. 6",
                "higher H fluctuates less (after convergence)",
                sweep,
                "std_within_mbps",
                -1,
                "H [m]",
                ctx,
                also="cv_within",
            ),
            height_loss_claim(sweep, ctx),
        ]
        if how:
            claims[0].reason += f"; ppo = {how}"
        return StudyResult(name, figs, csvs, claims, sweep_summary(sweep, "H"))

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


def sweep_note(ctx: StudyContext, params: TimeseriesParams, what: str, how: str = "") -> str:
    """The figure's footnote: the sweep's fixed values, planner, seeds and how ppo was trained."""
    n_seeds = ctx.num_seeds(params.num_seeds)
    return (
        f"{ctx.scenario.name}: {what}, planner '{params.planner}', "
        f"mean of {n_seeds} held-out seeds" + (f"; ppo = {how}" if how else "")
    )


def sweep_summary(sweep: Sweep, short: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for v, st in zip(sweep.values, sweep.stats):
        out.update({f"{short}{v:g}_{k}": val for k, val in st.items() if k != "window_slots"})
    return out


def run_altitude_timeseries_study(
    scenario: Scenario | str | Path, out_dir: str | Path, **kw: Any
) -> StudyResult:
    """Run Fig. 6 alone (keyword arguments: the Params plus ``quick``, ``policy_for``, ...)."""
    return run_standalone("altitude_timeseries", scenario, out_dir, **{"name": "fig6", **kw})
