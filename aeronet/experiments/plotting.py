"""Shared figure and table helpers of the studies: one style, PNG + PDF, CSV rows.

matplotlib is imported lazily (:func:`pyplot`), so that validating a scenario's ``studies``
section at load time does not pay for it; the Agg backend is forced (no display).
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: Line colours of a sweep (one per swept value), colour-blind friendly and print safe.
SWEEP_COLOURS = ("#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#F0E442")
#: Fixed colours per allocator / planner, so every figure uses the same one for the same thing.
NAMED_COLOURS = {
    "exact": "black",
    "qos_heuristic": "#0072B2",
    "dual_ascent": "#D55E00",
    "equal": "#009E73",
    "proportional_fair": "#CC79A7",
    "ppo": "#0072B2",
    "greedy": "#D55E00",
    "centroid": "#009E73",
    "kmeans_hover": "0.45",
    "random": "#CC79A7",
}

_STYLE = {
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
}


def pyplot() -> Any:
    """``matplotlib.pyplot`` with the Agg backend and the studies' style applied."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(_STYLE)
    return plt


def colour(name: str, index: int = 0) -> str:
    """The fixed colour of a named allocator/planner, else the ``index``-th sweep colour."""
    return NAMED_COLOURS.get(name, SWEEP_COLOURS[index % len(SWEEP_COLOURS)])


def sweep_colour(index: int) -> str:
    return SWEEP_COLOURS[index % len(SWEEP_COLOURS)]


def figures_dir(out_dir: Path) -> Path:
    d = Path(out_dir) / "figures"
    d.mkdir(parents=True, exist_ok=True)
    return d


def studies_dir(out_dir: Path) -> Path:
    d = Path(out_dir) / "studies"
    d.mkdir(parents=True, exist_ok=True)
    return d


def savefig(fig: Any, out_dir: Path, name: str, note: str | None = None) -> list[Path]:
    """Write ``out_dir/figures/<name>.png`` and ``.pdf``, close the figure, return both paths.

    ``note`` is printed small under the axes (how the numbers were obtained: budgets, seeds),
    so a figure read out of context still says what it shows.
    """
    plt = pyplot()
    if note:
        # just under everything drawn so far (tight bbox, inches), so no blank band opens up
        box = fig.get_tightbbox(fig.canvas.get_renderer())
        x, y = box.x0 / fig.get_figwidth(), box.y0 / fig.get_figheight()
        fig.text(x, y - 0.01, note, fontsize=7, color="0.3", ha="left", va="top")
    d = figures_dir(out_dir)
    paths = [d / f"{name}.png", d / f"{name}.pdf"]
    for p in paths:
        fig.savefig(p, bbox_inches="tight")
    plt.close(fig)
    return paths


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Rows of dicts -> CSV (columns: the union of keys, first-seen order). Floats keep 6
    significant digits so diffs between runs stay readable."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    columns: list[str] = []
    for r in rows:
        columns += [k for k in r if k not in columns]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(v) for k, v in r.items()})
    return path


def read_csv(path: Path) -> list[dict[str, str]]:
    with Path(path).open(newline="") as fh:
        return list(csv.DictReader(fh))


def _fmt(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def spearman(x: Iterable[float], y: Iterable[float]) -> float:
    """Spearman rank correlation (average ranks for ties) over the pairs where both values are
    finite (a NaN, e.g. a sweep value without a feasible slot, is left out, not ranked); NaN if
    fewer than 2 such points or a constant series. Used to call a trend (e.g. 'higher H
    fluctuates less') from a sweep."""
    xa, ya = np.asarray(list(x), float), np.asarray(list(y), float)
    keep = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[keep], ya[keep]
    if xa.size < 2 or np.ptp(xa) == 0 or np.ptp(ya) == 0:
        return float("nan")
    rx, ry = _ranks(xa), _ranks(ya)
    return float(np.corrcoef(rx, ry)[0, 1])


def _ranks(a: np.ndarray) -> np.ndarray:
    order = np.argsort(a, kind="stable")
    ranks = np.empty_like(a)
    ranks[order] = np.arange(a.size, dtype=float)
    for v in np.unique(a):  # average the ranks of ties
        tie = a == v
        ranks[tie] = ranks[tie].mean()
    return ranks


def fmt_list(values: Iterable[float], digits: int = 1) -> str:
    """``[1.0, 2.5]`` -> ``"1.0, 2.5"`` (for Claim.measured strings)."""
    return ", ".join(f"{v:.{digits}f}" for v in values)
