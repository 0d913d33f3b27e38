"""``report.md`` of a run: the planner table, and each figure beside the paper's claim."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from aeronet.config import Scenario

PLANNER_COLUMNS = (
    ("mean_reward", "mean reward / slot", "{:.3f}"),
    ("mean_sum_rate_mbps", "sum rate [Mbps]", "{:.1f}"),
    ("jain", "Jain fairness", "{:.3f}"),
    ("qos_satisfaction", "QoS satisfied", "{:.3f}"),
    ("infeasible_share", "infeasible slots", "{:.3f}"),
    ("outage_share", "outage (users/slot)", "{:.3f}"),
)


def _fmt(x: float | None, fmt: str) -> str:
    return "-" if x is None or not np.isfinite(x) else fmt.format(x)


def _training_section(out: Path) -> list[str]:
    curve = out / "policy" / "training_curve.csv"
    if not curve.is_file():
        return []
    with curve.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return []
    meta_path = out / "policy" / "complete.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    lines = ["## PPO training", ""]
    first, last = rows[0], rows[-1]
    lines.append(
        f"{last['iteration']} iterations; mean reward per slot {float(first['slot_reward']):.3f} "
        f"(first iteration) -> {float(last['slot_reward']):.3f} (last); training wall time "
        f"{meta.get('wall_s', float('nan')):.0f} s (the run that trained it; a cache hit costs 0)."
    )
    if "update_s" in first:
        collect = np.mean([float(r["collect_s"]) for r in rows])
        update = np.mean([float(r["update_s"]) for r in rows])
        speed = np.mean([float(r["env_steps_per_s"]) for r in rows])
        lines.append(
            f"Per iteration: collection {collect:.2f} s (simulator, allocation, look-ahead, policy "
            f"inference), PPO update {update:.2f} s; {speed:.0f} env-steps/s end to end. "
            "TensorBoard: `tensorboard --logdir policy/` (rsl-rl's own event files)."
        )
    fig = _plot_curve(rows, out / "figures" / "training_curve.png")
    if fig is not None:
        lines += ["", f"![training curve](figures/{fig.name})"]
    return [*lines, ""]


def _plot_curve(rows: list[dict[str, str]], path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.array([float(r["iteration"]) for r in rows])
    ret = np.array([float(r["slot_reward"]) for r in rows])
    if not np.isfinite(ret).any():
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(it, ret)
    ax.set_xlabel("PPO iteration")
    ax.set_ylabel("mean reward per slot")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    fig.savefig(path.with_suffix(".pdf"))
    plt.close(fig)
    return path


def write_report(scenario: Scenario, summary: Any, out: Path, city: Any) -> Path:
    """Write ``out/report.md`` from the run summary (planner metrics, study results)."""
    heights = [b.height_m for b in city.buildings]
    lines = [
        f"# AeroNet run: {scenario.name}",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')} - config hash `{scenario.config_hash()}` "
        f"- resolved config in `config.yaml`.",
        "",
        f"Scenario: {scenario.description or scenario.name}. Area "
        f"{scenario.world.area_m[0]:.0f} x {scenario.world.area_m[1]:.0f} m, "
        f"{scenario.users.num_users} users ({scenario.users.num_groups} groups of "
        f"{scenario.users.group_size}), {scenario.uav.count} UAV(s) at "
        f"{scenario.uav.altitude_m:.0f} m, v_max {scenario.uav.speed_max_mps:.0f} m/s, "
        f"{scenario.world.horizon_slots} slots of {scenario.world.dt_s:g} s, C_f "
        f"{scenario.allocation.fronthaul_bps / 1e6:.0f} Mbps, allocator "
        f"`{scenario.allocation.allocator.name}`.",
        "",
        f"City (`{scenario.city.name}`): {len(heights)} buildings"
        + (
            f", heights {min(heights):.1f}-{max(heights):.1f} m (mean {np.mean(heights):.1f} m)"
            if heights
            else ""
        )
        + "; footprints in `city.geojson`.",
        "",
    ]
    notes = (getattr(city, "report", None) or {}).get("assumptions", [])
    if notes:  # the source's reading and assumptions (GeoJSON: crs, heights, repairs, crops)
        lines += ["What the city source read and assumed (also in `run.log`):", ""]
        lines += [f"- {note}" for note in notes] + [""]
    lines += _training_section(out)
    if summary.planners:
        ev = scenario.evaluation
        lines += [
            "## Planner comparison",
            "",
            f"{ev.num_seeds} held-out seeds ({ev.seed_start}..{ev.seed_start + ev.num_seeds - 1}),"
            " every planner on the same seeds; means over seeds and slots.",
            "",
            "| planner | " + " | ".join(c[1] for c in PLANNER_COLUMNS) + " |",
            "|---" * (len(PLANNER_COLUMNS) + 1) + "|",
        ]
        paired = any("minus_greedy" in row for row in summary.planners.values())
        if paired:
            lines[-2] = lines[-2][:-1] + "| headroom share | vs greedy (95 % CI) |"
            lines[-1] = lines[-1] + "---|---|"
        for name, row in summary.planners.items():
            cells = [_fmt(row.get(key), fmt) for key, _, fmt in PLANNER_COLUMNS]
            if paired:
                cells.append(_fmt(row.get("headroom_share"), "{:.3f}"))
                d, h = row.get("minus_greedy"), row.get("minus_greedy_ci95")
                cells.append(
                    "-" if name == "greedy" else f"{_fmt(d, '{:+.4f}')} +- {_fmt(h, '{:.4f}')}"
                )
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        best = max(summary.planners, key=lambda n: summary.planners[n]["mean_reward"])
        lines += ["", f"Highest mean reward: **{best}**."]
        if paired:
            lines += [
                "",
                "Headroom share = (planner - kmeans_hover) / (greedy - kmeans_hover) on the mean "
                "reward (0 = hovering at the k-means start, 1 = the one-step greedy look-ahead). "
                "'vs greedy' is the mean per-seed difference of the mean reward per slot, paired "
                "over the same seeds, with its 95 % Student-t half-width. One training seed "
                "(the run's); `benchmarks/bench_learning.py` measures three.",
            ]
        lines.append("")
    for study in summary.studies:
        lines += [f"## {study.name}", ""]
        for fig in study.figures:
            if fig.suffix in (".png", ".gif"):
                lines.append(f"![{study.name}]({fig.relative_to(out).as_posix()})")
        if study.claims:
            lines += [
                "",
                "| paper's claim | measured | verdict | likely reason |",
                "|---|---|---|---|",
            ]
            for c in study.claims:
                lines.append(f"| {c.paper_claim} | {c.measured} | **{c.verdict}** | {c.reason} |")
        if study.csvs:
            lines += [
                "",
                "Data: " + ", ".join(f"`{p.relative_to(out).as_posix()}`" for p in study.csvs),
            ]
        lines.append("")
    t = summary.timings_s
    lines += ["## Timings", "", ", ".join(f"{k} {v:.0f} s" for k, v in t.items()), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
