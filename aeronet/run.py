"""``python -m aeronet.run SCENARIO``: the main job (see ``--help``)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from aeronet.errors import AeroNetError

EPILOG = """\
stages: (1) train the PPO planner, or reuse the cached policy trained on the identical config
(key: a hash of every section training sees; cache in $AERONET_CACHE or ~/.cache/aeronet);
(2) evaluate every planner of `evaluation.planners` on the held-out seeds; (3) run the
studies declared under `studies:` (the paper's Figs. 3-7); (4) write report.md.

An interrupted run resumes when started again with the same --out (training continues from
its last checkpoint). A complete run folder is never overwritten.

examples:
  python -m aeronet.run scenarios/paper.yaml
  python -m aeronet.run scenarios/paper.yaml --quick --out runs/smoke
  python -m aeronet.run scenarios/paper.yaml --study fig5 --set allocation.fronthaul_bps=200e6
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m aeronet.run",
        description="Reproduce the paper end to end from a scenario YAML.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", type=Path, help="scenario YAML, e.g. scenarios/paper.yaml")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value (validated like the file), e.g. --set uav.altitude_m=150; "
        "repeatable",
    )
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<name>-<time>)")
    p.add_argument(
        "--quick", action="store_true", help="the whole pipeline on a tiny budget (< 1 minute)"
    )
    p.add_argument(
        "--study",
        dest="studies",
        action="append",
        default=None,
        metavar="NAME",
        help="run only this study (repeatable); skips the planner comparison",
    )
    p.add_argument("--no-studies", action="store_true", help="train and evaluate only")
    p.add_argument(
        "--device", default=None, help="override the scenario's device (cpu, cuda, auto)"
    )
    p.add_argument("--cache-dir", type=Path, default=None, help="policy cache folder")
    p.add_argument(
        "--executor",
        choices=("serial", "local", "ray"),
        default="local",
        help="where the studies' evaluation cells run: serial (this process), local (a process "
        "pool, one worker per core, one torch thread each; default) or ray; the numbers are "
        "the same on each",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="--executor ray: the cluster to join (default: start a local Ray)",
    )
    p.add_argument("--quiet", action="store_true", help="log to run.log only")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        from aeronet.config import load_scenario
        from aeronet.experiments.pipeline import RunOptions, run

        scenario = load_scenario(args.scenario, args.overrides)
        out = args.out or Path("runs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        studies = [] if args.no_studies else args.studies
        opts = RunOptions(
            out_dir=out,
            quick=args.quick,
            studies=studies,
            evaluate=args.studies is None,
            device=args.device,
            cache_dir=args.cache_dir,
            echo=not args.quiet,
            overrides=list(args.overrides),
            executor=args.executor,
            ray_address=args.ray_address,
        )
        run(scenario, opts)
    except AeroNetError as exc:
        print(f"aeronet: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"aeronet: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("aeronet: interrupted; run again with the same --out to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
