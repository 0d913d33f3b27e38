"""Drawing the world with matplotlib (Agg, no display): the city, users by group, UAVs."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.patches import Polygon as MplPolygon

GROUP_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink")
INDIVIDUAL_COLOUR = "0.35"


def group_colour(group: int) -> str:
    return INDIVIDUAL_COLOUR if group < 0 else GROUP_COLOURS[group % len(GROUP_COLOURS)]


def draw_city(ax: Any, buildings: list, area_m: tuple[float, float], colorbar: bool = True) -> Any:
    """Buildings as polygons shaded by roof height (metres)."""
    patches, heights = [], []
    for b in buildings:
        patches.append(MplPolygon(np.asarray(b.footprint.exterior.coords), closed=True))
        heights.append(b.height_m)
    coll = PatchCollection(patches, cmap="Greys", edgecolor="0.3", linewidth=0.5, alpha=0.85)
    if heights:
        coll.set_array(np.asarray(heights))
        coll.set_clim(0, max(heights) * 1.15)
    ax.add_collection(coll)
    if colorbar and heights:
        plt.colorbar(coll, ax=ax, fraction=0.046, pad=0.04, label="building height [m]")
    ax.set_xlim(0, area_m[0])
    ax.set_ylim(0, area_m[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return coll


def render_frame(sim: Any, env_index: int = 0, size_px: int = 480) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 picture of environment ``env_index`` of a simulator."""
    fig, ax = plt.subplots(figsize=(size_px / 100, size_px / 100), dpi=100)
    draw_city(ax, sim.city.buildings, sim.area_m, colorbar=False)
    users = sim.mob.user_xy_m[env_index].cpu().numpy()
    groups = sim.mob.user_group[env_index].cpu().numpy()
    ax.scatter(users[:, 0], users[:, 1], c=[group_colour(int(g)) for g in groups], s=14, zorder=3)
    uav = sim.uav_xy_m[env_index].cpu().numpy()
    ax.scatter(uav[:, 0], uav[:, 1], marker="^", c="red", s=80, edgecolors="k", zorder=4)
    ax.set_title(f"slot {int(sim.slot[env_index])}")
    fig.tight_layout()
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img
