"""Throughput time series over a swept scenario key: what Figs. 6 and 7 share.

Each swept value is a scenario variant with its own planner params (for ``ppo``: its policy,
trained before any cell runs); every value is evaluated on the same held-out seeds, one executor
cell per value with its seeds batched, returning each episode's own series (needed for its
within-episode std). The
curve is the sum rate per slot averaged over seeds [Mbps]. "After convergence" is the last
``1 - settle_fraction`` of the episode (default: the second half); there each episode's temporal
std and coefficient of variation (CV = std / mean), averaged over seeds, and the mean
throughput are measured over the *feasible* slots (SPEC section 6: the paper ends an episode at
an infeasible slot, so it never records throughput in one), with the infeasible share beside
them; the same statistics over every slot (``*_all``) and under the paper's rule, each episode
cut at its first infeasible slot (``*_terminated``), are reported beside them. A figure module (:mod:`.fig6`, :mod:`.fig7`) says what is swept and how
its policies are trained (:meth:`TimeseriesStudy.points`), the labels, and its trend claim.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from aeronet.config import Scenario
from aeronet.experiments import plotting
from aeronet.experiments.studies import (
    Claim,
    StudyContext,
    StudyParams,
    check_planners,
    quick_reason,
    verdict_of,
)
from aeronet.experiments.sweep import SweepPlan, SweepPoint, SweepStudy, Table, per_seed_results

#: |Spearman rho| from which a trend over the sweep counts as established (partly: right sign).
TREND_RHO = 0.7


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
    """Statistics of ``(S, N)`` per-seed throughput [Mbps] over the settled window.

    NaN entries (slots left out: infeasible, or after the episode ended) are ignored; a seed
    with no slot left in the window counts in no mean (all NaN: every statistic NaN)."""
    w = settled(series, settle_fraction)
    with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows / columns
        curve = np.nanmean(w, 0)
        per_mean = np.nanmean(w, 1)
        per_std = np.nanstd(w, 1)
        cv = np.where(per_mean > 0, per_std / per_mean, np.nan)
        level = np.nanmean(curve)
        return {
            "mean_mbps": float(level),
            "std_within_mbps": float(np.nanmean(per_std)),
            "cv_within": float(np.nanmean(cv)),
            "std_curve_mbps": float(np.nanstd(curve)),
            "cv_curve": float(np.nanstd(curve) / max(level, 1e-12)),
            "window_slots": float(w.shape[1]),
            "counted_slot_share": float(np.isfinite(w).mean()),
        }


#: The slot sets the fluctuation statistics are computed on (suffix of the stats' keys):
#: "" feasible slots (SPEC section 6, the judged one), "_all" every slot, "_terminated" the
#: paper's rule: an episode ends at its first infeasible slot (``terminate_on_infeasible``).
SLOT_SETS = ("", "_all", "_terminated")


def slot_sets(total: np.ndarray, feasible: np.ndarray) -> dict[str, np.ndarray]:
    """``(S, N)`` throughput with the slots outside each of :data:`SLOT_SETS` set to NaN.

    ``feasible (S, N)`` bool: the slot was feasible and the episode had not ended (a scenario
    with ``terminate_on_infeasible`` marks the slots after its end dead). The paper's rule is
    applied to the same episodes, cut at their first infeasible slot: termination changes no
    trajectory (planners act on observations, users do not react), so the slots before the cut
    are exactly those of a terminating run.
    """
    ended = np.cumsum(~feasible, axis=1) > 0
    return {
        "": np.where(feasible, total, np.nan),
        "_all": total,
        "_terminated": np.where(ended, np.nan, total),
    }


def sweep_of(
    ctx: StudyContext,
    name: str,
    key: str,
    values: list[float],
    results: list[list[dict[str, Any]]],
    settle_fraction: float,
) -> Sweep:
    """The :class:`Sweep` of per-seed cell results ``results[value][seed]`` (each cell's
    ``series``: ``sum_rate_mbps`` and ``feasible`` per slot), logging one line per value."""
    series, stats = [], []
    for v, rows in zip(values, results):
        total = np.asarray([r["series"]["sum_rate_mbps"] for r in rows], float)  # (S,N)
        feasible = np.asarray([r["series"]["feasible"] for r in rows], float) >= 0.5
        if all("alive" in r["series"] for r in rows):  # cells cached before issue 11 lack it
            feasible &= np.asarray([r["series"]["alive"] for r in rows], float) >= 0.5
        series.append(total)
        st: dict[str, float] = {}
        for suffix, x in slot_sets(total, feasible).items():
            st.update({f"{k}{suffix}": val for k, val in series_stats(x, settle_fraction).items()})
        st["infeasible_share"] = float(np.mean(~settled(feasible, settle_fraction)))
        # the share of episodes the paper's rule ends before the window's last slot
        st["ended_share"] = float(np.mean(~feasible.all(1)))
        stats.append(st)
        ctx.log(
            f"{name}: {key}={v:g}: mean {st['mean_mbps']:.1f} Mbps, "
            f"std {st['std_within_mbps']:.2f} Mbps, CV {st['cv_within']:.3f} (feasible slots; "
            f"infeasible share {st['infeasible_share']:.3f}; all slots: CV {st['cv_within_all']:.3f})"
        )
    return Sweep(key, list(values), series, ctx.scenario.world.dt_s, settle_fraction, stats)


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
    infeasible = [st.get("infeasible_share", float("nan")) for st in sweep.stats]
    measured = (
        f"over feasible slots, {metric} by {label} ({plotting.fmt_list(sweep.values, 0)}) = "
        f"{plotting.fmt_list(ys, 3)}, Spearman rho = {rho:+.2f}; infeasible share = "
        f"{plotting.fmt_list(infeasible, 3)}"
    )
    if also:
        ys2, rho2 = trend(also)
        measured += f"; {also} = {plotting.fmt_list(ys2, 3)}, rho = {rho2:+.2f}"
    if f"{metric}_terminated" in sweep.stats[0]:
        yt, rt = trend(f"{metric}_terminated")
        ya, ra = trend(f"{metric}_all")
        ended = [st["ended_share"] for st in sweep.stats]
        measured += (
            f"; paper's rule (episode ends at its first infeasible slot, episodes ended "
            f"{plotting.fmt_list(ended, 2)}): {plotting.fmt_list(yt, 3)}, rho = {rt:+.2f}"
            f"; all slots: {plotting.fmt_list(ya, 3)}, rho = {ra:+.2f}"
        )
    return Claim(
        figure=figure,
        paper_claim=paper_claim,
        measured=measured,
        verdict=verdict_of(bool(ok and sign * rho >= TREND_RHO), bool(ok and sign * rho > 0)),
        reason=quick_reason(
            ctx,
            (
                f"trend = |rho| >= {TREND_RHO:g} with the right sign (partly: right sign only) "
                f"on {metric} over the feasible slots of the window (SPEC section 6); window = "
                f"last {100 * (1 - sweep.settle_fraction):.0f}% of the episode; the paper's "
                "rule and all slots are reported beside it, not judged"
            )
            + ("" if len(sweep.values) >= 3 else "; fewer than 3 values"),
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
        out.update(
            {f"{short}{v:g}_{k}": val for k, val in st.items() if not k.startswith("window_slots")}
        )
    return out


# ----------------------------------------------------------------------------------------
# The study: sweep -> cells (per value, every seed's series) -> table -> figure -> trend claim
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trend:
    """A figure's trend claim: ``sign * rho(value, metric) >= TREND_RHO`` is reproduced."""

    figure: str
    paper_claim: str
    metric: str
    sign: int
    label: str
    also: str | None = None


class TimeseriesStudy(SweepStudy):
    """A time-series sweep of one scenario key (subclasses: Figs. 6 and 7)."""

    per_seed = True
    #: the swept scenario key, its CSV column, its plot label, unit and summary prefix
    key: ClassVar[str]
    column: ClassVar[str]
    label: ClassVar[str]
    unit: ClassVar[str]
    short: ClassVar[str]
    #: the fluctuation metric plotted in panel (b), and its axis label
    metric: ClassVar[str]
    metric_label: ClassVar[str]
    trend: ClassVar[Trend]

    def points(
        self, ctx: StudyContext, params: Any, name: str
    ) -> tuple[list[float], list[Scenario], list[dict[str, Any]], str]:
        """``(values, variants, planner params, how)``: the swept values, the scenario variant
        and the planner params of each (policies trained here), how ``ppo`` was obtained."""
        raise NotImplementedError

    def fixed(self, params: Any) -> str:
        """What the sweep holds fixed, for the footnote and the title (e.g. ``K = 20``)."""
        raise NotImplementedError

    def title(self, params: Any) -> str:
        raise NotImplementedError

    def extra_claims(self, ctx: StudyContext, sweep: Sweep) -> list[Claim]:
        return []

    # -- the framework's stages ------------------------------------------------------------
    def sweep(self, ctx: StudyContext, params: Any, name: str) -> SweepPlan:
        values, variants, pparams, how = self.points(ctx, params, name)
        points = [
            SweepPoint({"value": v}, variant, params.planner, pp)
            for v, variant, pp in zip(values, variants, pparams)
        ]
        return SweepPlan(points, ctx.seeds(params.num_seeds), how)

    def table(
        self,
        ctx: StudyContext,
        params: Any,
        name: str,
        plan: SweepPlan,
        results: list[dict[str, Any]],
    ) -> Table:
        values = [p.key["value"] for p in plan.points]
        sweep = sweep_of(
            ctx, name, self.key, values, per_seed_results(results), params.settle_fraction
        )
        slots, rows = sweep_rows(sweep, self.column)
        return Table(sweep, {"timeseries": slots, "summary": rows})

    def figure(
        self, ctx: StudyContext, params: Any, name: str, plan: SweepPlan, table: Table
    ) -> list[Path]:
        return plot_timeseries(
            table.data,
            self.label,
            self.unit,
            self.metric,
            self.metric_label,
            ctx.out_dir,
            name,
            self.title(params),
            sweep_note(ctx, params, self.fixed(params), plan.how),
            smooth_slots=params.smooth_slots,
        )

    def claims(
        self, ctx: StudyContext, params: Any, name: str, plan: SweepPlan, table: Table
    ) -> list[Claim]:
        t = self.trend
        claims = [
            trend_claim(
                t.figure, t.paper_claim, table.data, t.metric, t.sign, t.label, ctx, t.also
            ),
            *self.extra_claims(ctx, table.data),
        ]
        if plan.how:
            claims[0].reason += f"; ppo = {plan.how}"
        return claims

    def summary(
        self, ctx: StudyContext, params: Any, plan: SweepPlan, table: Table
    ) -> dict[str, float]:
        return sweep_summary(table.data, self.short)


def check_group_members(params: TimeseriesParams, scenario: Scenario, users: list[int]) -> None:
    """ValueError if a swept user count is below the scenario's group members."""
    check_planners([params.planner])
    u = scenario.users
    low = [k for k in users if k < u.num_groups * u.group_size]
    if low:
        raise ValueError(
            f"num_users {low} are fewer than the scenario's group members "
            f"({u.num_groups} x {u.group_size})"
        )
