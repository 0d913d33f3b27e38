"""The hand-made mutants of issue 15, each applied to a scratch copy and tested (not a test).

Each mutant is a (file, old text, new text) replacement; the script copies the package and
the tests to a temporary folder, applies one mutant at a time, runs the named test files with
pytest and reports whether the suite caught it (a failing test) or not. Run from the
repository root: ``python benchmarks/issue_mutants.py`` (about a minute on an idle machine).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MUTANTS = [
    (
        "qos_heuristic replaced by the equal split",
        "aeronet/allocation/qos_heuristic.py",
        "        prob = normalize(gain_hz_per_w, active, budget)\n        if prob.a.shape[1] == 0:",
        "        from aeronet.allocation.equal import EqualAllocator\n\n"
        "        return EqualAllocator().allocate(gain_hz_per_w, active, budget)\n"
        "        prob = normalize(gain_hz_per_w, active, budget)\n        if prob.a.shape[1] == 0:",
        ["tests/test_behaviour_allocation.py"],
    ),
    (
        "qos_heuristic without the bandwidth-transfer loop",
        "aeronet/allocation/qos_heuristic.py",
        "        bl = self._bandwidth_loop(bl, sub, (prob.rate_min - sl) * sub.actf, db)\n",
        "",
        ["tests/test_behaviour_allocation.py"],
    ),
    (
        "strongest_gain picks the weakest UAV",
        "aeronet/core/association.py",
        "return gain.argmax(1)",
        "return gain.argmin(1)",
        ["tests/test_behaviour_association.py"],
    ),
    (
        "nearest picks the farthest UAV",
        "aeronet/core/association.py",
        "return d2.argmin(1)",
        "return d2.argmax(1)",
        ["tests/test_behaviour_association.py"],
    ),
    (
        "group reference points frozen",
        "aeronet/mobility/hybrid.py",
        "rp_step, walk = steps[:, :num_groups], steps[:, num_groups:]",
        "rp_step, walk = 0.0 * steps[:, :num_groups], steps[:, num_groups:]",
        ["tests/test_behaviour_mobility.py"],
    ),
    (
        "user speed cut to a quarter",
        "aeronet/mobility/hybrid.py",
        "self.step_max_m = params.speed_max_mps * world.dt_s",
        "self.step_max_m = 0.25 * params.speed_max_mps * world.dt_s",
        ["tests/test_behaviour_mobility.py"],
    ),
    (
        "members ignore their reference point",
        "aeronet/mobility/hybrid.py",
        "walk = torch.where(stay[..., None], target_step * scale[..., None], walk)",
        "walk = walk",
        ["tests/test_behaviour_mobility.py"],
    ),
    (
        "resume re-initialises the weights",
        "aeronet/train.py",
        "        infos = runner.load(str(ckpt_path), map_location=str(device)) or {}",
        "        infos = torch.load(str(ckpt_path), weights_only=False)['infos']",
        ["tests/test_behaviour_resume.py"],
    ),
    (
        "policy cache key ignores the channel section",
        "aeronet/experiments/policy_cache.py",
        '_NOT_TRAINING = ("name", "description", "evaluation", "studies")',
        '_NOT_TRAINING = ("name", "description", "evaluation", "studies", "channel")',
        ["tests/test_behaviour_policy_cache.py"],
    ),
    (
        "GeoJSON scales with swapped radii of curvature",
        "aeronet/city/geojson.py",
        "return n * math.cos(phi) * math.pi / 180.0, m * math.pi / 180.0",
        "return m * math.cos(phi) * math.pi / 180.0, n * math.pi / 180.0",
        ["tests/test_city.py"],
    ),
    (
        "centroid flies away from the users",
        "aeronet/planners/baselines.py",
        "return clip_to_disc(centres - sim.uav_xy_m, step)",
        "return clip_to_disc(sim.uav_xy_m - centres, step)",
        ["tests/test_behaviour_planners.py"],
    ),
    (
        "greedy picks the worst candidate",
        "aeronet/planners/greedy.py",
        "best = score.argmax(-1)",
        "best = score.masked_fill(score == -float('inf'), float('inf')).argmin(-1)",
        ["tests/test_behaviour_planners.py"],
    ),
    (
        "Fig. 7 claim with the wrong sign",
        "aeronet/experiments/fig7.py",
        '        "cv_within",\n        +1,\n        "K",',
        '        "cv_within",\n        -1,\n        "K",',
        ["tests/test_behaviour_claims.py"],
    ),
]


def main() -> int:
    caught = 0
    with tempfile.TemporaryDirectory() as tmp:
        for label, rel, old, new, tests in MUTANTS:
            work = Path(tmp) / "repo"
            shutil.rmtree(work, ignore_errors=True)
            for part in ("aeronet", "tests", "scenarios", "pyproject.toml"):
                src = ROOT / part
                (shutil.copytree if src.is_dir() else shutil.copy)(src, work / part)
            path = work / rel
            text = path.read_text()
            if text.count(old) != 1:
                print(f"?? {label}: the original text is not found once in {rel}")
                continue
            path.write_text(text.replace(old, new))
            cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
            res = subprocess.run(cmd, cwd=work, capture_output=True, text=True)
            ok = res.returncode == 1
            caught += ok
            print(f"{'caught' if ok else 'MISSED'}: {label} (pytest exit {res.returncode})")
    print(f"{caught} of {len(MUTANTS)} hand-made mutants caught")
    return 0 if caught == len(MUTANTS) else 1


if __name__ == "__main__":
    raise SystemExit(main())
