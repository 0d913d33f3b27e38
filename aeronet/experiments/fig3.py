"""Fig. 3: one episode's user and UAV trajectories over the city, plus an animated GIF.

Users are drawn coloured by their *current* group (a user that joins or leaves changes colour
along its path; individuals grey); joins (circles) and leaves (crosses) are detected from changes
of ``user_group`` between slots, so any mobility plugin works. Group reference points are dashed,
the UAV red with start/end markers, buildings shaded by height.

Claim "the UAV tracks the user clusters": on ``num_seeds`` held-out seeds (the figure shows the
first) the mean horizontal distance from the UAV to the users' centroid and to the nearest
group RP, for the planner and for the static ``kmeans_hover`` baseline on the same seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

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

#: Relative reduction of the distance to the nearest group RP that counts as "tracking".
TRACK_GAIN = 0.10


class TrajectoryStudy(StagedStudy):
    """Type ``trajectories``."""

    class Params(StudyParams):
        seed: int | None = Field(None, description="episode seed (default evaluation.seed_start)")
        planner: str = "ppo"
        baseline: str = Field("kmeans_hover", description="the planner the tracking is compared to")
        num_seeds: int = Field(8, ge=1, le=1000, description="seeds of the tracking claim")
        train_iterations: int | None = Field(None, ge=1, description="None: the main policy")
        gif: bool = True
        gif_fps: int = Field(10, ge=1, le=50)
        gif_max_frames: int = Field(120, ge=2, le=600)
        tail_slots: int = Field(15, ge=1, le=1000, description="trail length in the GIF [slots]")

    @staticmethod
    def check_scenario(params: Params, scenario: Scenario) -> None:
        check_planners([params.planner, params.baseline])

    # -- sweep (the planner and its baseline) -> measure (traced rollouts) -> table -> ...
    def sweep(self, ctx: StudyContext, params: Params, name: str) -> SweepPlan:
        variant = ctx.eval_scenario(ctx.scenario)
        points = []
        for planner in (params.planner, params.baseline):
            _spec, pp = ctx.planner(planner, ctx.scenario, params.train_iterations)
            points.append(SweepPoint({"planner": planner}, variant, planner, pp))
        return SweepPlan(points, ctx.seeds(params.num_seeds, start=params.seed))

    def measure(self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan) -> Any:
        """Rollouts in process: the figure needs whole traces, not a cell's summary."""
        from aeronet.experiments.evaluate import rollout

        seeds = plan.seeds
        runs = {}
        for pt in ctx.progress(plan.points, desc=f"{name} planners", total=len(plan.points)):
            spec = ctx.planner_spec(pt.planner)
            runs[pt.planner] = rollout(
                pt.variant, spec, seeds, ctx.num_envs(len(seeds)), pt.planner_params, ctx.device
            )
        return runs

    def table(
        self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan, results: Any
    ) -> Table:
        import torch

        from aeronet.core.simulator import build_city, resolve_device

        variant, seeds, runs = plan.points[0].variant, plan.seeds, results
        ro = runs[params.planner]
        device = resolve_device(ctx.device or variant.device)
        # the host-side building list only (the city is seeded: the rollouts' exact city)
        buildings = build_city(variant, device, getattr(torch, variant.dtype)).buildings
        trace = {k: ro.arrays[k][0] for k in ("uav_xy", "user_xy", "group", "rp_xy")}
        dist = {p: tracking_distances(r.arrays) for p, r in runs.items()}
        joined, left = membership_events(trace["group"])
        rows_d = [
            {
                "planner": p,
                "seed": s,
                "to_centroid_m": d["centroid"][i],
                "to_nearest_rp_m": d["rp"][i],
            }
            for p, d in dist.items()
            for i, s in enumerate(seeds)
        ]
        data = {
            "trace": trace,
            "buildings": buildings,
            "dist": dist,
            "joined": joined,
            "left": left,
        }
        csvs = {"trace": trace_rows(trace, variant.world.dt_s, seeds[0]), "tracking": rows_d}
        return Table(data, csvs)

    def figure(
        self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan, table: Table
    ) -> list[Path]:
        variant, d = plan.points[0].variant, table.data
        trace, buildings = d["trace"], d["buildings"]
        area, dt = tuple(variant.world.area_m), variant.world.dt_s
        note = (
            f"{variant.name}: planner '{params.planner}', seed {plan.seeds[0]}, H = "
            f"{variant.uav.altitude_m:g} m, v_max = {variant.uav.speed_max_mps:g} m/s; "
            f"{int(d['joined'].sum())} joins, {int(d['left'].sum())} leaves"
        )
        figs = plot_trajectories(
            trace, buildings, area, dt, ctx.out_dir, name, params.planner, note
        )
        if params.gif:
            gif = ctx.figures / f"{name}.gif"
            animate(
                trace,
                buildings,
                area,
                dt,
                gif,
                params.gif_fps,
                params.tail_slots,
                params.gif_max_frames,
            )
            figs.append(gif)
        return figs

    def claims(
        self, ctx: StudyContext, params: Params, name: str, plan: SweepPlan, table: Table
    ) -> list[Claim]:
        return [tracking_claim(table.data["dist"], params.planner, params.baseline, ctx)]

    def summary(
        self, ctx: StudyContext, params: Params, plan: SweepPlan, table: Table
    ) -> dict[str, float]:
        d = table.data
        summary = {
            f"{p}_to_{k}_m": float(np.mean(dd[k]))
            for p, dd in d["dist"].items()
            for k in ("centroid", "rp")
        }
        summary.update(joins=float(d["joined"].sum()), leaves=float(d["left"].sum()))
        return summary


# ----------------------------------------------------------------------------------------
# Measurements (pure numpy, testable on synthetic arrays)
# ----------------------------------------------------------------------------------------
def membership_events(group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``group (N, K)`` -> ``joined, left (N, K)`` bool: user k joined / left a group at slot n.

    A direct switch from one group to another counts as a leave and a join.
    """
    g = np.asarray(group)
    prev, cur = g[:-1], g[1:]
    changed = prev != cur
    joined = np.zeros_like(g, dtype=bool)
    left = np.zeros_like(g, dtype=bool)
    joined[1:] = changed & (cur >= 0)
    left[1:] = changed & (prev >= 0)
    return joined, left


def tracking_distances(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per seed ``(S,)``, the mean over slots of the horizontal distance [m] from the users'
    centroid to the nearest UAV (``centroid``) and from each UAV to its nearest group RP,
    averaged over UAVs (``rp``; NaN without groups); ``drift``: the farthest the centroid gets
    from its first position. Arrays ``(S, N, ...)`` as in a Rollout."""
    uav = np.asarray(arrays["uav_xy"], float)  # (S,N,U,2)
    users = np.asarray(arrays["user_xy"], float)  # (S,N,K,2)
    rp = np.asarray(arrays["rp_xy"], float)  # (S,N,G,2)
    centroid = users.mean(2)  # (S,N,2)
    to_c = np.linalg.norm(uav - centroid[:, :, None], axis=-1).min(-1)  # nearest UAV
    if rp.shape[2] == 0:
        to_rp = np.full(to_c.shape, np.nan)
    else:
        d = np.linalg.norm(uav[:, :, :, None] - rp[:, :, None], axis=-1)  # (S,N,U,G)
        to_rp = d.min(-1).mean(-1)  # each UAV's nearest RP, averaged over UAVs
    drift = np.linalg.norm(centroid - centroid[:, :1], axis=-1).max(1)
    return {"centroid": to_c.mean(1), "rp": to_rp.mean(1), "drift": drift}


def tracking_claim(
    dist: dict[str, dict[str, np.ndarray]], planner: str, baseline: str, ctx: StudyContext
) -> Claim:
    """Verdict on the distance to the nearest group RP (the clusters), the paper's words;
    reproduced if the planner is >= TRACK_GAIN closer than the static baseline."""
    p, b = dist[planner], dist[baseline]
    pc, bc = float(np.mean(p["centroid"])), float(np.mean(b["centroid"]))
    pr, br = float(np.nanmean(p["rp"])), float(np.nanmean(b["rp"]))
    gain = 1.0 - pr / br if br > 0 else float("nan")
    wins = int(np.sum(p["rp"] < b["rp"]))
    drift = float(np.mean(p["drift"]))
    return Claim(
        figure="Fig. 3",
        paper_claim="the UAV tracks the user clusters",
        measured=(
            f"mean distance to the nearest group RP {pr:.1f} m ({planner}) vs {br:.1f} m "
            f"({baseline}), {100 * gain:+.0f}% closer, closer in {wins}/{len(p['rp'])} seeds; to "
            f"the users' centroid {pc:.1f} m vs {bc:.1f} m (the centroid drifts only {drift:.0f} m "
            "per episode)"
        ),
        verdict=verdict_of(bool(gain >= TRACK_GAIN), bool(gain > 0 or pc < bc)),
        reason=quick_reason(
            ctx,
            f"tracking = >= {100 * TRACK_GAIN:g}% closer to the group RPs than the static "
            f"{baseline} start (the k-means point, which stays near the slowly drifting users' "
            "centroid); the reward favours rate and fairness over all users, not proximity",
        ),
    )


def trace_rows(trace: dict[str, np.ndarray], dt_s: float, seed: int) -> list[dict[str, Any]]:
    """The figure's episode as rows: one per slot and entity (uav / user / rp)."""
    rows: list[dict[str, Any]] = []
    for n in range(trace["uav_xy"].shape[0]):
        t = (n + 1) * dt_s
        for kind, xy in (
            ("uav", trace["uav_xy"][n]),
            ("user", trace["user_xy"][n]),
            ("rp", trace["rp_xy"][n]),
        ):
            for i, (x, y) in enumerate(xy):
                g = int(trace["group"][n, i]) if kind == "user" else (i if kind == "rp" else -1)
                rows.append(
                    {
                        "seed": seed,
                        "time_s": t,
                        "kind": kind,
                        "index": i,
                        "x_m": x,
                        "y_m": y,
                        "group": g,
                    }
                )
    return rows


# ----------------------------------------------------------------------------------------
# Drawing
# ----------------------------------------------------------------------------------------
def _user_segments(
    user_xy: np.ndarray, group: np.ndarray, start: int = 1
) -> tuple[np.ndarray, list[str]]:
    """Segments ``(M, 2, 2)`` of every user between consecutive slots from ``start``, with the
    colour of the group the user is in at the segment's end."""
    from aeronet.render import group_colour

    a, b = user_xy[start - 1 : -1], user_xy[start:]  # (n,K,2)
    segs = np.stack([a, b], 2).reshape(-1, 2, 2)
    cols = [group_colour(int(g)) for g in group[start:].reshape(-1)]
    return segs, cols


def plot_trajectories(
    trace: dict[str, np.ndarray],
    buildings: list,
    area_m: tuple[float, float],
    dt_s: float,
    out_dir: Path,
    name: str,
    planner: str,
    note: str | None = None,
) -> list[Path]:
    """The static Fig. 3 (PNG + PDF)."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    from aeronet.render import INDIVIDUAL_COLOUR, draw_city, group_colour

    plt = plotting.pyplot()
    uav, users, group, rp = trace["uav_xy"], trace["user_xy"], trace["group"], trace["rp_xy"]
    n = uav.shape[0]
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    draw_city(ax, buildings, area_m)
    if n > 1:
        segs, cols = _user_segments(users, group)
        ax.add_collection(LineCollection(segs, colors=cols, linewidths=0.9, alpha=0.85, zorder=2))
    last = [group_colour(int(g)) for g in group[-1]]
    ax.scatter(
        users[-1, :, 0], users[-1, :, 1], c=last, s=14, edgecolors="k", linewidths=0.4, zorder=4
    )
    for g in range(rp.shape[1]):
        ax.plot(rp[:, g, 0], rp[:, g, 1], ls="--", lw=0.8, color=group_colour(g), zorder=3)
        ax.plot(
            rp[-1, g, 0], rp[-1, g, 1], marker="*", ms=9, color=group_colour(g), mec="k", zorder=5
        )
    joined, left = membership_events(group)
    nj, kj = np.nonzero(joined)
    ax.scatter(
        users[nj, kj, 0],
        users[nj, kj, 1],
        s=34,
        facecolors="none",
        zorder=5,
        edgecolors=[group_colour(int(group[a, b])) for a, b in zip(nj, kj)],
        linewidths=1.2,
    )
    nl, kl = np.nonzero(left)
    ax.scatter(
        users[nl, kl, 0],
        users[nl, kl, 1],
        s=30,
        marker="x",
        zorder=5,
        c=[group_colour(int(group[a - 1, b])) for a, b in zip(nl, kl)],
        linewidths=1.2,
    )
    for u in range(uav.shape[1]):
        ax.plot(uav[:, u, 0], uav[:, u, 1], color="red", lw=1.2, alpha=0.85, zorder=6)
        ax.plot(*uav[0, u], marker="o", ms=8, mfc="white", mec="red", mew=2, zorder=7)
        ax.plot(*uav[-1, u], marker="^", ms=10, color="red", mec="k", zorder=7)
    handles = [
        Line2D([], [], color=group_colour(g), lw=1.5, label=f"group {g + 1}")
        for g in range(rp.shape[1])
    ]
    handles += [
        Line2D([], [], color=INDIVIDUAL_COLOUR, lw=1.5, label="individual"),
        Line2D([], [], color="0.3", ls="--", marker="*", lw=0.8, label="group RP (end *)"),
        Line2D([], [], ls="", marker="o", mfc="none", mec="0.2", label="join"),
        Line2D([], [], ls="", marker="x", color="0.2", label="leave"),
        Line2D([], [], color="red", lw=2, marker="o", mfc="white", label="UAV (start o, end ^)"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize=7)
    ax.grid(False)
    ax.set_title(f"Trajectories of users and UAV over {n * dt_s:g} s (planner: {planner})")
    fig.tight_layout()
    return plotting.savefig(fig, out_dir, name, note=note)


def animate(
    trace: dict[str, np.ndarray],
    buildings: list,
    area_m: tuple[float, float],
    dt_s: float,
    path: Path,
    fps: int = 10,
    tail_slots: int = 15,
    max_frames: int = 120,
) -> Path:
    """An animated GIF of the episode (small: 5 in at 64 dpi, <= ``max_frames`` frames).

    The static part (city, axes) is drawn once and each frame only blits the moving artists,
    written with Pillow: about 10x faster than ``FuncAnimation`` + ``PillowWriter``, which
    redraws the whole figure (axes, ticks, every building) twice per frame.
    """
    from matplotlib.collections import LineCollection
    from PIL import Image

    from aeronet.render import draw_city, group_colour

    plt = plotting.pyplot()
    uav, users, group, rp = trace["uav_xy"], trace["user_xy"], trace["group"], trace["rp_xy"]
    n = uav.shape[0]
    frames = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    fig, ax = plt.subplots(figsize=(5, 5), dpi=64)
    draw_city(ax, buildings, area_m, colorbar=False)
    ax.grid(False)
    ax.set_title("users by group (grey: individual), RPs *, UAV ^")
    kw = {"animated": True}
    tails = LineCollection([], linewidths=0.9, alpha=0.8, zorder=2, **kw)
    ax.add_collection(tails)
    pts = ax.scatter(
        users[0, :, 0], users[0, :, 1], s=16, edgecolors="k", linewidths=0.3, zorder=4, **kw
    )
    rp_colours = [group_colour(g) for g in range(rp.shape[1])]
    rps = ax.scatter(
        rp[0, :, 0], rp[0, :, 1], marker="*", s=70, zorder=5, c=rp_colours, edgecolors="k", **kw
    )
    (uav_tail,) = ax.plot([], [], color="red", lw=1.6, zorder=6, **kw)
    drone = ax.scatter(
        uav[0, :, 0], uav[0, :, 1], marker="^", s=90, c="red", edgecolors="k", zorder=7, **kw
    )
    clock = ax.text(
        0.02,
        0.97,
        "",
        transform=ax.transAxes,
        va="top",
        fontsize=9,
        zorder=8,
        bbox={"fc": "white", "alpha": 0.8, "lw": 0},
        **kw,
    )
    fig.tight_layout()
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for i in frames:
        lo = max(0, i - tail_slots)
        segs, cols = _user_segments(users[lo : i + 1], group[lo : i + 1]) if i > lo else ([], [])
        tails.set_segments(segs)
        tails.set_color(cols)
        pts.set_offsets(users[i])
        pts.set_facecolor([group_colour(int(g)) for g in group[i]])
        rps.set_offsets(rp[i] if rp.shape[1] else np.zeros((0, 2)))
        # one polyline per UAV, separated by NaN so the tails of different UAVs are not joined
        gap = np.full((uav.shape[1], 1), np.nan)
        tx, ty = (np.hstack([uav[lo : i + 1, :, d].T, gap]).ravel() for d in (0, 1))
        uav_tail.set_data(tx, ty)
        drone.set_offsets(uav[i])
        clock.set_text(f"t = {(i + 1) * dt_s:g} s")
        fig.canvas.restore_region(background)
        for artist in (tails, pts, rps, uav_tail, drone, clock):
            ax.draw_artist(artist)
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        images.append(
            Image.fromarray(rgb.copy()).quantize(colors=128, method=Image.Quantize.FASTOCTREE)
        )
    plt.close(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def run_trajectory_study(
    scenario: Scenario | str | Path, out_dir: str | Path, **kw: Any
) -> StudyResult:
    """Run Fig. 3 alone (keyword arguments: the Params plus ``quick``, ``policy_for``, ...)."""
    return run_standalone("trajectories", scenario, out_dir, **{"name": "fig3", **kw})
