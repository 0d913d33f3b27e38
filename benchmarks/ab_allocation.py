"""Algorithm 1 of the working tree against another revision's, in one process, on look-ahead
maps captured from a short training run (the states training really asks about).

    python benchmarks/ab_allocation.py --rev 2b25c2c
    python benchmarks/ab_allocation.py --rev 2b25c2c --set uav.speed_max_mps=40

Only ``aeronet/allocation/qos_heuristic.py`` is taken from ``--rev`` (the rest of the package
is the working tree's). Both versions allocate every captured map, alternating map by map, for
``--rounds`` rounds; the figure is the sum of each map's fastest time, so a slow moment of a
noisy machine costs one sample, not the comparison. The outputs must be equal bit for bit.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import runpy
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from aeronet.allocation.qos_heuristic import QoSHeuristic

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible")


def capture_maps(iterations: int, overrides: list[str], maps: int) -> list[tuple]:
    """The look-ahead's allocation inputs ``(gain, active, budget)`` of a training run (calls of
    more than 1,000 rows: the candidate worlds, not the env step's own cells)."""
    caps: list[tuple] = []
    allocate = QoSHeuristic.allocate

    def spy(self: QoSHeuristic, gain: torch.Tensor, active: torch.Tensor, budget: object):
        if gain.shape[0] > 1000 and len(caps) < maps:
            caps.append((gain.clone(), active.clone(), budget))
        return allocate(self, gain, active, budget)

    sets = [x for kv in overrides for x in ("--set", kv)]
    with tempfile.TemporaryDirectory() as out:
        argv = sys.argv
        sys.argv = ["aeronet.train", str(ROOT / "scenarios" / "paper.yaml"), "--out", out]
        sys.argv += ["--iterations", str(iterations), *sets]
        QoSHeuristic.allocate = spy  # type: ignore[method-assign]
        try:  # the training's own progress lines are not this benchmark's output
            with (
                contextlib.redirect_stdout(io.StringIO()),
                contextlib.redirect_stderr(io.StringIO()),
            ):
                runpy.run_module("aeronet.train", run_name="__main__")
        except SystemExit:
            pass
        finally:
            QoSHeuristic.allocate = allocate  # type: ignore[method-assign]
            sys.argv = argv
    return caps


def module_at(rev: str) -> object:
    """``aeronet.allocation.qos_heuristic`` as it is at git revision ``rev``."""
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:aeronet/allocation/qos_heuristic.py"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    path = Path(tempfile.mkdtemp()) / "qos_heuristic_at_rev.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("qos_heuristic_at_rev", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # pydantic resolves the Params annotations through it
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", default="HEAD", help="the revision to compare with")
    ap.add_argument("--set", nargs="*", default=[], help="scenario overrides, key=value")
    ap.add_argument("--iterations", type=int, default=2, help="training iterations to capture")
    ap.add_argument("--maps", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=11)
    args = ap.parse_args()
    torch.set_num_threads(1)
    caps = capture_maps(args.iterations, args.set, args.maps + 5)[5:]  # past the warm-up
    old = module_at(args.rev).QoSHeuristic()  # type: ignore[attr-defined]
    new = QoSHeuristic()
    for c in caps:
        a, b = old.allocate(*c), new.allocate(*c)
        if not all(torch.equal(getattr(a, f), getattr(b, f)) for f in FIELDS):
            raise SystemExit(f"the allocations differ from {args.rev}'s")
    best = {"old": [float("inf")] * len(caps), "new": [float("inf")] * len(caps)}
    for r in range(args.rounds):
        for i, c in enumerate(caps):
            pair = (("old", old), ("new", new)) if r % 2 == 0 else (("new", new), ("old", old))
            for name, alloc in pair:
                t = time.perf_counter()
                alloc.allocate(*c)
                best[name][i] = min(best[name][i], time.perf_counter() - t)
    o, n = (1e3 * sum(best[k]) / len(caps) for k in ("old", "new"))
    rows = caps[0][0].shape[0]
    print(f"torch {torch.__version__}, 1 thread, {len(caps)} look-ahead maps of {rows} rows")
    print(f"overrides: {' '.join(args.set) or '(none)'}; the allocations are equal bit for bit")
    print(
        f"ms per map (sum of per-map minima, {args.rounds} rounds): {args.rev} {o:.2f}, "
        f"working tree {n:.2f}: {o / n:.3f}x"
    )


if __name__ == "__main__":
    main()
