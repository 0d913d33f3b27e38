"""The main job: validate, train (or reuse), evaluate every planner, run the studies, report.

A run folder is self-contained::

    run.json            status ("running" until the very end, then "complete"), timings
    run.log             everything printed, with timestamps
    config.yaml         the resolved, validated scenario
    city.geojson        the buildings (local metres, ``height_m`` property)
    policy/             checkpoint.pt, policy.pt (TorchScript), training_curve.csv
    planners.csv        the planner comparison on held-out seeds
    traces/             <planner>_seed<k>.npz per evaluated episode
    figures/            PNG + PDF of every figure (and the Fig. 3 GIF)
    studies/            per-study CSVs
    report.md           each figure beside the paper's claim, the planner table
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import yaml

from aeronet.city.free_ground import check_free_ground
from aeronet.config import PluginSpec, Scenario, with_overrides
from aeronet.core.simulator import build_city, resolve_device
from aeronet.errors import ConfigError
from aeronet.experiments.evaluate import rollout, save_traces, summarize
from aeronet.experiments.paired import add_paired_comparison, per_seed_reward
from aeronet.experiments.policy_cache import PolicyCache, training_key

#: What ``--quick`` changes: the whole pipeline on a tiny budget (tests use it).
QUICK_OVERRIDES = (
    "world.horizon_slots=20",
    "train.iterations=2",
    "train.num_envs=8",
    "train.num_steps_per_env=8",
    "train.save_interval=1",
    "evaluation.num_seeds=2",
    "evaluation.num_envs=2",
)


class RunLog:
    """Writes each line to the console (stderr) and to ``run.log``."""

    def __init__(self, path: Path | None, echo: bool = True) -> None:
        self.path, self.echo, self.t0 = path, echo, time.time()

    def __call__(self, msg: str) -> None:
        line = f"[{time.time() - self.t0:7.1f}s] {msg}"
        if self.echo:
            print(line, file=sys.stderr, flush=True)
        if self.path is not None:
            with self.path.open("a") as f:
                f.write(line + "\n")


def progress_bar(iterable: Iterable | None = None, desc: str = "", total: int | None = None) -> Any:
    """A tqdm bar on stderr (ETA included); plain iteration if tqdm is unavailable."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return iterable
    # disable=None: bars only on a terminal; logs and CI get the per-stage lines instead.
    return tqdm(
        iterable,
        desc=desc,
        total=total,
        file=sys.stderr,
        leave=False,
        dynamic_ncols=True,
        disable=None,
    )


@dataclass
class RunOptions:
    out_dir: Path
    quick: bool = False
    studies: list[str] | None = None  # None: all declared; []: none
    evaluate: bool = True
    device: str | None = None
    cache_dir: Path | None = None
    echo: bool = True
    # The user's --set overrides, re-applied after --quick's so that the user's win.
    overrides: list[str] = field(default_factory=list)
    # Where the studies' evaluation cells run: serial, local (a process pool) or ray.
    executor: str = "serial"
    ray_address: str | None = None  # executor "ray": a cluster address (None: a local Ray)


@dataclass
class RunSummary:
    out_dir: Path
    planners: dict[str, dict[str, float]] = field(default_factory=dict)
    per_seed_reward: dict[str, Any] = field(default_factory=dict)  # name -> (S,) array
    studies: list[Any] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)


def prepare_run_dir(out_dir: Path, scenario: Scenario) -> bool:
    """Create or reuse ``out_dir``; True if resuming an interrupted run of the same config.

    A complete run, a folder of another config, or a non-empty folder that is not a run are
    never overwritten.
    """
    meta = out_dir / "run.json"
    if out_dir.exists() and any(out_dir.iterdir()):
        if not meta.is_file():
            raise ConfigError(f"--out {out_dir}: exists, is not empty and is not an AeroNet run")
        info = json.loads(meta.read_text())
        if info.get("status") == "complete":
            raise ConfigError(f"--out {out_dir}: holds a complete run; choose another --out")
        if info.get("config_hash") != scenario.config_hash():
            raise ConfigError(
                f"--out {out_dir}: holds an interrupted run of a different config; "
                "choose another --out"
            )
        return True
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: not writable ({exc.strerror or exc})") from None
    return False


def _write_meta(out_dir: Path, scenario: Scenario, status: str, extra: dict | None = None) -> None:
    info = {"status": status, "scenario": scenario.name, "config_hash": scenario.config_hash()}
    info.update(extra or {})
    tmp = out_dir / "run.json.tmp"
    tmp.write_text(json.dumps(info, indent=2))
    tmp.replace(out_dir / "run.json")


#: The learned planners the run trains itself (when no ``policy_path`` is given): ``ppo``
#: observes the scenario's ``observation`` section, ``ppo_eq13`` eq. (13) alone.
LEARNED = ("ppo", "ppo_eq13")


def _planner_needs_policy(spec: PluginSpec) -> bool:
    return spec.name in LEARNED and "policy_path" not in spec.params


class TrainProgress:
    """Training progress of every policy: a tqdm bar per label and a log line every 10 %."""

    def __init__(self, log: RunLog) -> None:
        self.log = log
        self.bars: dict[str, Any] = {}

    def __call__(self, label: str, row: dict) -> None:
        bar = self.bars.get(label)
        if bar is None:
            bar = progress_bar(total=row["total"], desc=f"train {label}")
            bar.update(row["iteration"] - 1)
            self.bars[label] = bar
        bar.update(1)
        bar.set_postfix(r=f"{row['slot_reward']:.2f}", rate=f"{row['mean_sum_rate_mbps']:.0f}Mb")
        if row["iteration"] % max(1, row["total"] // 10) == 0 or row["iteration"] == row["total"]:
            self.log(
                f"train {label}: it {row['iteration']}/{row['total']} "
                f"reward/slot {row['slot_reward']:.3f} sum-rate {row['mean_sum_rate_mbps']:.1f} Mbps "
                f"ETA {row['eta_s']:.0f}s"
            )
        if row["iteration"] == row["total"]:
            bar.close()
            self.bars.pop(label, None)


@dataclass
class Run:
    """What the stages of one run share: the resolved scenario, the folder, the log, the
    policy cache and the summary being filled in."""

    scenario: Scenario
    opts: RunOptions
    log: RunLog
    cache: PolicyCache
    summary: RunSummary
    t0: float = field(default_factory=time.time)
    city: Any = None
    policy_path: Path | None = None
    eq13_policy_path: Path | None = None
    executor: Any = None  # the studies' cell executor, started on first use (cell_executor)

    def cell_executor(self) -> Any:
        """The run's one cell executor (``--executor``): stage 2 and every study share it, so
        a local pool's workers start once; :func:`run` closes it."""
        if self.executor is None:
            from aeronet.experiments.executor import make_executor

            self.executor = make_executor(self.opts.executor, self.opts.ray_address)
        return self.executor

    @property
    def out(self) -> Path:
        return self.opts.out_dir

    def main_policy(self) -> Path:
        """The run's own PPO policy (trained or taken from the cache once, copied to
        ``policy/``)."""
        if self.policy_path is None:
            t = time.time()
            self.policy_path = self.cache.policy_for(self.scenario)
            folder = self.policy_path.parent
            dst = self.out / "policy"
            dst.mkdir(exist_ok=True)
            for name in ("checkpoint.pt", "policy.pt", "training_curve.csv", "complete.json"):
                if (folder / name).is_file():
                    shutil.copy2(folder / name, dst / name)
            for events in folder.glob("events.out.tfevents.*"):  # rsl-rl's TensorBoard files
                shutil.copy2(events, dst / events.name)
            self.summary.timings_s["train"] = time.time() - t
        return self.policy_path

    def eq13_policy(self) -> Path:
        """The ``ppo_eq13`` row's policy: PPO on the same world observing eq. (13) alone
        (copied to ``policy_eq13/``)."""
        if self.eq13_policy_path is None:
            t = time.time()
            sc = self.learned_scenario(PluginSpec(name="ppo_eq13"))
            self.eq13_policy_path = self.cache.policy_for(sc)
            dst = self.out / "policy_eq13"
            dst.mkdir(exist_ok=True)
            for name in ("policy.pt", "training_curve.csv", "complete.json"):
                if (self.eq13_policy_path.parent / name).is_file():
                    shutil.copy2(self.eq13_policy_path.parent / name, dst / name)
            self.summary.timings_s["train_eq13"] = time.time() - t
        return self.eq13_policy_path

    def learned_policy(self, spec: PluginSpec) -> Path:
        """The policy a learned planner row flies (see :data:`LEARNED`)."""
        return self.eq13_policy() if spec.name == "ppo_eq13" else self.main_policy()

    def learned_scenario(self, spec: PluginSpec) -> Scenario:
        """The training problem of a learned planner row (see :data:`LEARNED`)."""
        if spec.name == "ppo_eq13":
            from aeronet.planners.ppo import EQ13_OVERRIDES

            return with_overrides(self.scenario, list(EQ13_OVERRIDES))
        return self.scenario

    def train_side_by_side(self, specs: list[PluginSpec], workers: int) -> None:
        """Stage 1: every policy of the run trained in ``workers`` processes, as one schedule:
        the learned rows' (``ppo``, ``ppo_eq13``) and every study's, fine-tunes after their
        parent (:mod:`aeronet.experiments.training_plan`). The same weights bit for bit as one
        by one; the rows and the studies then find them in the cache. The stage's wall time
        is ``timings_s["train_side_by_side"]``."""
        from aeronet.experiments.training_plan import study_requests

        t = time.time()
        requests = [(self.learned_scenario(s), None, None) for s in specs]  # deduped there
        requests += study_requests(
            self.scenario, self.study_names(), self.cache, self.out, self.opts.quick
        )
        trained = self.cache.train_side_by_side(requests, workers)
        if trained:
            self.summary.timings_s["train_side_by_side"] = time.time() - t
            self.log(f"stage 1: {trained} policies trained side by side in {time.time() - t:.1f} s")

    def study_names(self) -> list[str]:
        """The studies this run runs (the scenario's, or those of ``--study``)."""
        if self.opts.studies is None:
            return list(self.scenario.studies)
        return list(self.opts.studies)

    def policy_for(
        self, sc: Scenario, it: int | None = None, init_from: Path | None = None
    ) -> Path:
        """A study's ``policy_for``: the main policy for the run's own training key, else the
        cache's."""
        if self._is_main(sc, it, init_from):
            return self.main_policy()
        return self.cache.policy_for(sc, it, init_from=init_from)

    def _is_main(self, sc: Scenario, it: int | None, init_from: Path | None) -> bool:
        """Whether a study's request is the run's own main training problem."""
        return init_from is None and training_key(sc, it) == training_key(self.scenario)

    def prefetch(
        self, requests: list[tuple[Scenario, int | None, Path | None]], workers: int
    ) -> None:
        """Train a study's independent policies side by side (``workers`` processes); the
        run's main policy is never among them (it is trained in stage 1)."""
        rest = [r for r in requests if not self._is_main(*r)]
        t = time.time()
        if self.cache.train_side_by_side(rest, workers):
            self.log(f"side-by-side training done in {time.time() - t:.1f} s")


def resolve_scenario(scenario: Scenario, opts: RunOptions) -> Scenario:
    """The scenario as this run uses it (``--quick``, ``--device``), checked before anything is
    written: the device exists, the ``--study`` names are declared. Sets the thread count."""
    if opts.quick:
        scenario = with_overrides(scenario, [*QUICK_OVERRIDES, *opts.overrides])
    if opts.device is not None:
        scenario = with_overrides(scenario, [f"device={opts.device}"])
    resolve_device(scenario.device)  # fail before anything is written
    # Every stage runs with the scenario's thread count, whether or not training ran (a cache
    # hit skips it); on 2 cores extra threads only add contention.
    torch.set_num_threads(scenario.train.torch_threads)
    if opts.studies:
        unknown = [s for s in opts.studies if s not in scenario.studies]
        if unknown:
            known = ", ".join(scenario.studies) or "(none declared)"
            raise ConfigError(
                f"--study {', '.join(unknown)}: not in the scenario; declared: {known}"
            )
    return scenario


def open_run(scenario: Scenario, opts: RunOptions) -> Run:
    """Create (or resume) the run folder, start the log, mark the run as running."""
    out = opts.out_dir
    resuming = prepare_run_dir(out, scenario)
    log = RunLog(out / "run.log", echo=opts.echo)
    log(("resuming" if resuming else "starting") + f" run of {scenario.name!r} in {out}")
    _write_meta(out, scenario, "running")
    cache = PolicyCache(opts.cache_dir, progress=TrainProgress(log), log=log)
    return Run(scenario, opts, log, cache, RunSummary(out))


def write_world(run: Run) -> None:
    """``config.yaml`` (the resolved scenario) and ``city.geojson`` (the buildings)."""
    (run.out / "config.yaml").write_text(yaml.safe_dump(run.scenario.to_dict(), sort_keys=False))
    run.city = build_city(run.scenario, torch.device("cpu"), torch.float64)
    (run.out / "city.geojson").write_text(json.dumps(run.city.to_geojson()))
    run.log(f"city: {run.city.num_buildings} buildings ({run.city.num_pieces} convex pieces)")
    for line in run.city.report.get("assumptions", []):  # what the source read and assumed
        run.log(f"city: {line}")
    try:  # any city plugin, before training: users need free ground (built-ins check at load)
        check_free_ground(run.city.buildings, tuple(run.scenario.world.area_m))
    except ValueError as exc:
        raise ConfigError(f"city {run.scenario.city.name!r}: {exc}") from None


def train_policy(run: Run) -> None:
    """Stage 1: the learned planners' policies, if a planner to evaluate needs one, and on a
    process pool every policy the studies will ask for (one schedule: :meth:`Run.train_side_by_side`)."""
    planners = run.scenario.evaluation.planners if run.opts.evaluate else []
    specs = [s for s in planners if _planner_needs_policy(s)]
    if run.opts.executor != "serial" and not run.opts.quick:
        # every policy of the run at once, one core each (a tiny --quick budget would not
        # repay the workers' start-up)
        run.train_side_by_side(specs, max(1, os.cpu_count() or 1))
    for spec in specs:
        run.log(f"stage 1: {spec.name} policy")
        run.learned_policy(spec)


def evaluate_planners(run: Run) -> None:
    """Stage 2: every planner on the held-out seeds; traces and ``planners.csv``."""
    if not run.opts.evaluate:
        return
    t = time.time()
    scenario, log = run.scenario, run.log
    ev = scenario.evaluation
    seeds = list(range(ev.seed_start, ev.seed_start + ev.num_seeds))
    log(f"stage 2: evaluating {len(ev.planners)} planners on {len(seeds)} held-out seeds")
    jobs = []
    for spec in ev.planners:
        params = {}
        if _planner_needs_policy(spec):
            params = {"policy_path": str(run.learned_policy(spec))}
        jobs.append((spec, params))
    for spec, ro in zip(ev.planners, _planner_rollouts(run, jobs, seeds)):
        save_traces(ro, run.out / "traces")
        run.summary.planners[spec.name] = s = summarize(ro)
        run.summary.per_seed_reward[spec.name] = per_seed_reward(ro)
        log(
            f"  {spec.name:>14}: reward {s['mean_reward']:.3f}  sum-rate "
            f"{s['mean_sum_rate_mbps']:.1f} Mbps  Jain {s['jain']:.3f}  QoS "
            f"{s['qos_satisfaction']:.3f}  infeasible {s['infeasible_share']:.3f}"
        )
    add_paired_comparison(run.summary.planners, run.summary.per_seed_reward)
    _write_planner_table(run.summary.planners, run.out / "planners.csv")
    run.summary.timings_s["evaluate"] = time.time() - t


def _rollout_job(
    scenario: dict[str, Any], spec: dict[str, Any], seeds: list[int], params: dict[str, Any]
) -> Any:
    """In a worker: one planner's stage-2 rollout, with the main process's thread count."""
    from aeronet.config import load_scenario

    sc = load_scenario(scenario)
    torch.set_num_threads(sc.train.torch_threads)
    return rollout(
        sc, PluginSpec.model_validate(spec), seeds, sc.evaluation.num_envs, planner_params=params
    )


def _planner_rollouts(
    run: Run, jobs: list[tuple[PluginSpec, dict[str, Any]]], seeds: list[int]
) -> Iterable[Any]:
    """Stage 2's rollouts, in planner order. With the local executor on the CPU they run on its
    process pool, one planner per worker at a time (the same thread count as here, so the same
    bits); otherwise, and for ``--quick`` (whose rollouts would not repay the workers'
    start-up), here, one after another."""
    scenario = run.scenario
    pooled = (
        run.opts.executor == "local"
        and not run.opts.quick
        and resolve_device(scenario.device).type == "cpu"
        and len(jobs) > 1
        and run.cell_executor().workers > 1  # the pool the studies use, sized by the executor
    )
    if not pooled:
        ev = scenario.evaluation
        for spec, params in jobs:
            n_slots = scenario.world.horizon_slots * -(-len(seeds) // min(ev.num_envs, len(seeds)))
            bar = progress_bar(total=n_slots, desc=f"eval {spec.name}")
            yield rollout(
                scenario,
                spec,
                seeds,
                num_envs=ev.num_envs,
                planner_params=params,
                on_slot=lambda _n, b=bar: b.update(1),
            )
            bar.close()
        return
    pool = run.cell_executor().process_pool()  # the studies' workers, warm for them after
    sc = scenario.to_dict()
    futures = [
        pool.submit(_rollout_job, sc, spec.model_dump(mode="json"), seeds, params)
        for spec, params in jobs
    ]
    for fut in futures:
        yield fut.result()


def run_studies(run: Run) -> None:
    """Stage 3: the declared studies (or those of ``--study``), cells on the executor."""
    scenario, opts = run.scenario, run.opts
    names = run.study_names()
    if not names:
        return
    from aeronet.experiments.studies import StudyContext, run_study

    executor = run.cell_executor()
    ctx = StudyContext(
        scenario=scenario,
        out_dir=run.out,
        quick=opts.quick,
        policy_for=run.policy_for,
        log=run.log,
        progress=progress_bar,
        device=opts.device,
        executor=executor,
        prefetch=lambda reqs: run.prefetch(reqs, getattr(executor, "workers", 1)),
    )
    run.log(f"studies: evaluation cells on executor {executor.name!r}")
    for name in names:
        t = time.time()
        run.log(f"stage 3: study {name} ({scenario.studies[name].type})")
        run.summary.studies.append(run_study(name, scenario.studies[name], ctx))
        run.summary.timings_s[f"study_{name}"] = time.time() - t


def write_outputs(run: Run) -> None:
    """``report.md`` and the run marked complete."""
    from aeronet.experiments.report import write_report

    run.summary.timings_s["total"] = time.time() - run.t0
    write_report(run.scenario, run.summary, run.out, run.city)
    _write_meta(run.out, run.scenario, "complete", {"timings_s": run.summary.timings_s})
    run.log(f"done in {run.summary.timings_s['total']:.0f}s: {run.out / 'report.md'}")


#: The stages of a run, in order (each a function of the :class:`Run`).
STAGES = (write_world, train_policy, evaluate_planners, run_studies, write_outputs)


def run(scenario: Scenario, opts: RunOptions) -> RunSummary:
    """Execute the whole pipeline into ``opts.out_dir``. Raises AeroNetError on bad input."""
    state = open_run(resolve_scenario(scenario, opts), opts)
    try:
        for stage in STAGES:
            stage(state)
    finally:
        if state.executor is not None:
            state.executor.close()
    return state.summary


def _write_planner_table(rows: dict[str, dict[str, float]], path: Path) -> None:
    keys = [
        "mean_reward",
        "mean_return",
        "mean_sum_rate_mbps",
        "jain",
        "qos_satisfaction",
        "infeasible_share",
        "episodes",
        "headroom_share",
        "minus_greedy",
        "minus_greedy_ci95",
    ]
    lines = ["planner," + ",".join(keys)]
    for name, r in rows.items():
        lines.append(name + "," + ",".join(f"{r.get(k, float('nan')):.6g}" for k in keys))
    path.write_text("\n".join(lines) + "\n")
