"""PPO training with rsl-rl-lib: the one module that talks to rsl-rl.

The rsl-rl configuration dict is built from the typed :class:`aeronet.config.TrainConfig`
afresh for every runner (rsl-rl mutates the dict it is given). Training is driven one
iteration at a time so that AeroNet owns the progress line, the training curve, atomic
checkpoints (``checkpoint.pt``, resumable) and the TorchScript export (``policy.pt``).

Multi-GPU: under ``torchrun --nproc_per_node N``, rsl-rl's own distributed mode is used (it
reads ``WORLD_SIZE``/``RANK``/``LOCAL_RANK``); each rank simulates its own environments on
``cuda:LOCAL_RANK`` and only rank 0 writes files.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from aeronet.config import Scenario, TrainConfig
from aeronet.core.simulator import Simulator, resolve_device
from aeronet.envs.vec import AeroNetVecEnv
from aeronet.errors import ConfigError

CHECKPOINT = "checkpoint.pt"
POLICY = "policy.pt"
CURVE = "training_curve.csv"
CANDIDATES = "candidates"  # train.select's snapshots: policy_<it>.pt, checkpoint_<it>.pt
SELECTION = "selection.json"


def rsl_rl_config(train: TrainConfig) -> dict[str, Any]:
    """A fresh rsl-rl ``OnPolicyRunner`` configuration for ``train``."""
    model = {
        "class_name": "MLPModel",
        "hidden_dims": list(train.hidden_dims),
        "activation": train.activation,
        "obs_normalization": train.obs_normalization,
    }
    return {
        "num_steps_per_env": train.num_steps_per_env,
        "save_interval": train.save_interval,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "actor": {
            **model,
            "distribution_cfg": {
                "class_name": "GaussianDistribution",
                "init_std": train.init_noise_std,
            },
        },
        "critic": dict(model),
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": train.num_learning_epochs,
            "num_mini_batches": train.num_mini_batches,
            "clip_param": train.clip_param,
            "gamma": train.gamma,
            "lam": train.lam,
            "value_loss_coef": train.value_loss_coef,
            "entropy_coef": train.entropy_coef,
            "learning_rate": train.learning_rate,
            "max_grad_norm": train.max_grad_norm,
            "schedule": train.schedule,
            "desired_kl": train.desired_kl if train.desired_kl is not None else 0.01,
        },
    }


@dataclass
class TrainResult:
    """Where training left its files, and how it went."""

    out_dir: Path
    checkpoint: Path
    policy: Path
    iterations: int
    wall_s: float
    curve: list[dict[str, float]] = field(default_factory=list)
    #: iteration of the kept policy (``train.select``; the last iteration without selection)
    selected_iteration: int | None = None


def _distributed() -> tuple[int, int, int]:
    return (
        int(os.getenv("WORLD_SIZE", "1")),
        int(os.getenv("RANK", "0")),
        int(os.getenv("LOCAL_RANK", "0")),
    )


def make_runner(
    sim: Simulator | None,
    train: TrainConfig,
    device: str | None = None,
    log_dir: str | Path | None = None,
    env: Any = None,
) -> Any:
    """An rsl-rl ``OnPolicyRunner`` over ``sim`` (or over ``env``, a ready ``VecEnv`` such as
    :class:`~aeronet.envs.sharded.ShardedVecEnv`; ``sim`` is then None).

    With ``log_dir`` rsl-rl's own logger writes TensorBoard event files there (``tensorboard
    --logdir`` on the policy folder); without it training is silent.
    """
    from rsl_rl.runners import OnPolicyRunner

    if env is None:
        env = AeroNetVecEnv(
            sim,
            cfg={"scenario": sim.scenario.to_dict()},
            correction_weight=train.correction_weight,
        )
    torch.manual_seed(train.seed)
    # rsl-rl prints the model architectures on construction; keep the console for progress.
    with contextlib.redirect_stdout(io.StringIO()):
        runner = OnPolicyRunner(
            env,
            rsl_rl_config(train),
            log_dir=None if log_dir is None else str(log_dir),
            device=device or str(sim.device),
        )
    return runner


def zero_action_head(runner: Any) -> None:
    """Zero the weights and bias of the actor's output layer (the mean-action rows), so the
    untrained policy's mean action is exactly 0 for every observation. The Gaussian's std is
    its own parameter and keeps ``init_noise_std``; the critic is untouched."""
    actor = runner.alg.actor
    last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    rows = runner.env.num_actions
    with torch.no_grad():
        last.weight[:rows].zero_()
        last.bias[:rows].zero_()


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train_policy(
    scenario: Scenario,
    out_dir: str | Path,
    iterations: int | None = None,
    num_envs: int | None = None,
    progress: Callable[[dict[str, float]], None] | None = None,
    resume: bool = True,
    init_from: str | Path | None = None,
    tensorboard: bool = True,
    collect_workers: int = 1,
) -> TrainResult:
    """Train PPO on ``scenario`` and write ``checkpoint.pt``, ``policy.pt``, the curve.

    Resumes from ``out_dir/checkpoint.pt`` when it exists (and ``resume``), so an interrupted
    run continues from its last checkpoint. ``progress`` receives one dict per iteration
    (iteration, total, mean_return, mean_sum_rate_mbps, eta_s, ...).

    ``init_from`` (a ``checkpoint.pt`` of a policy with the same observation size) warm-starts
    a fresh run from those actor and critic weights, the observation normaliser included; the
    optimiser starts afresh. Used to fine-tune the paper policy for each cell of a sweep.

    rsl-rl drives the whole loop (one ``runner.learn`` call); AeroNet hooks its logger to
    write the curve, the progress and the atomic checkpoints, and replaces its per-interval
    ``model_<it>.pt`` files with the one ``checkpoint.pt``. ``tensorboard``: rsl-rl's writer
    puts its event files (losses, action std, collection and update times) in ``out_dir``.

    ``collect_workers > 1`` simulates the environments in that many processes
    (:class:`~aeronet.envs.sharded.ShardedVecEnv`, CPU only): the same policy bit for bit,
    collected on more cores.

    Raises:
        ConfigError: ``collect_workers > 1`` with ``train.warm_start``, under ``torchrun``, or
            on a GPU device.
    """
    train = scenario.train
    if collect_workers < 1:
        raise ConfigError(f"collection workers must be >= 1, got {collect_workers}")
    total = iterations if iterations is not None else train.iterations
    world, rank, local_rank = _distributed()
    device = resolve_device(scenario.device)
    if world > 1:
        device = torch.device(f"cuda:{local_rank}")
    torch.set_num_threads(train.torch_threads)
    out = Path(out_dir)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    log_dir = out if tensorboard else None
    if collect_workers > 1:
        # the workers stop however training ends, also if building the runner fails
        with _sharded_env(scenario, num_envs or train.num_envs, collect_workers, world) as env:
            runner = make_runner(None, train, device=str(device), log_dir=log_dir, env=env)
            return _train(runner, scenario, out, total, resume, init_from, progress, rank, device)
    sim = Simulator(
        scenario, num_envs=num_envs or train.num_envs, device=device, seed=train.seed + 7919 * rank
    )
    runner = make_runner(sim, train, device=str(device), log_dir=log_dir)
    return _train(runner, scenario, out, total, resume, init_from, progress, rank, device)


def _sharded_env(scenario: Scenario, num_envs: int, workers: int, world_size: int) -> Any:
    """:func:`train_policy`'s collection workers (checked first)."""
    from aeronet.envs.sharded import ShardedVecEnv

    if world_size > 1:
        raise ConfigError("collection workers do not combine with torchrun: use one or the other")
    if scenario.train.warm_start.planner is not None:
        raise ConfigError(
            "train.warm_start flies its teacher on the simulator itself: train with one "
            "collection worker"
        )
    train = scenario.train
    return ShardedVecEnv(
        scenario,
        num_envs,
        workers,
        seed=train.seed,
        correction_weight=train.correction_weight,
        threads=train.torch_threads,
        cfg={"scenario": scenario.to_dict()},
    )


def _train(
    runner: Any,
    scenario: Scenario,
    out: Path,
    total: int,
    resume: bool,
    init_from: str | Path | None,
    progress: Callable[[dict[str, float]], None] | None,
    rank: int,
    device: torch.device,
) -> TrainResult:
    """:func:`train_policy` once its runner is built."""
    train = scenario.train
    env: AeroNetVecEnv = runner.env
    ckpt_path, curve_rows = out / CHECKPOINT, []
    start = 0
    if resume and ckpt_path.is_file():
        infos = runner.load(str(ckpt_path), map_location=str(device)) or {}
        start = int(infos.get("iteration", 0))
        curve_rows = list(infos.get("curve", []))
        runner.current_learning_iteration = start
    elif init_from is not None:
        runner.load(
            str(init_from),
            load_cfg={"actor": True, "critic": True, "optimizer": False, "iteration": False},
            map_location=str(device),
        )
    else:
        if train.zero_init_actions:
            zero_action_head(runner)
        if train.warm_start.planner is not None:
            from aeronet.warm_start import warm_start

            warm_start(runner, train)
    t0 = time.time()
    rows_per_iteration = env.num_envs * train.num_steps_per_env
    log_iteration = runner.logger.log

    def on_iteration(*args: Any, **kwargs: Any) -> None:
        """rsl-rl's logger call at the end of iteration ``it`` (0-based): log, then ours."""
        log_iteration(*args, **kwargs)  # writes only when rsl-rl has a writer (TensorBoard)
        it = int(kwargs["it"])
        collect_s, update_s = float(kwargs["collect_time"]), float(kwargs["learn_time"])
        window = env.tracker.pop_window()  # this iteration's rollout, per slot
        row = {
            "iteration": it + 1,
            "mean_return": env.tracker.recent_mean("return"),
            "slot_reward": window["reward"],
            "mean_sum_rate_mbps": window["sum_rate_bps"] / 1e6,
            "mean_jain": window["jain"],
            "qos_satisfaction": window["qos_satisfaction"],
            "infeasible_share": window["infeasible"],
            "action_std": float(kwargs["action_std"].detach().mean()),
            "value_loss": float(kwargs["loss_dict"].get("value", float("nan"))),
            "surrogate_loss": float(kwargs["loss_dict"].get("surrogate", float("nan"))),
            "collect_s": collect_s,
            "update_s": update_s,
            "env_steps_per_s": rows_per_iteration / max(collect_s + update_s, 1e-9),
            "iteration_s": collect_s + update_s,
        }
        curve_rows.append(row)
        row["eta_s"] = (time.time() - t0) / (it + 1 - start) * (total - it - 1)
        if rank == 0 and (it + 1) % train.save_interval == 0 and it + 1 < total:
            _save(runner, ckpt_path, it + 1, curve_rows, scenario)
        every = train.select.every
        # Snapshots for train.select (the final policy is a candidate anyway).
        if rank == 0 and every and (it + 1) % every == 0 and it + 1 < total:
            cand = out / CANDIDATES
            cand.mkdir(exist_ok=True)
            _save(runner, cand / f"checkpoint_{it + 1}.pt", it + 1, curve_rows, scenario)
            export_policy(runner, cand / f"policy_{it + 1}.pt")
        if progress is not None and rank == 0:
            with contextlib.redirect_stdout(console):  # rsl-rl's prints are muted, not ours
                progress({**row, "total": total})

    console = sys.stdout
    runner.logger.log = on_iteration
    # rsl-rl stores the git state of the code it trains with: AeroNet's, not its own.
    runner.logger.git_status_repos = [str(Path(__file__).resolve().parent)]
    # AeroNet's atomic checkpoint.pt (above and at the end) replaces rsl-rl's model_<it>.pt.
    runner.save = lambda *_args, **_kwargs: None
    if start < total:
        with contextlib.redirect_stdout(io.StringIO()):
            runner.learn(total - start)
        runner.current_learning_iteration = total
    if rank == 0:
        if not ckpt_path.is_file() or start < total:
            _save(runner, ckpt_path, total, curve_rows, scenario)
        export_policy(runner, out / POLICY)
        write_curve(curve_rows, out / CURVE)
    selected = total
    if rank == 0 and train.select.every and start < total:
        selected = select_checkpoint(scenario, out, total)
    return TrainResult(out, ckpt_path, out / POLICY, total, time.time() - t0, curve_rows, selected)


def select_checkpoint(scenario: Scenario, out: Path, total: int) -> int:
    """``train.select``: fly every snapshot in ``out/candidates`` and the final policy on the
    validation episodes, keep the best (mean reward per slot; a tie keeps the later one) as
    ``out/policy.pt`` and ``out/checkpoint.pt`` (its ``infos`` then say which iteration it is)
    and write ``out/selection.json``. Returns the kept iteration."""
    import shutil

    from aeronet.experiments.evaluate import rollout
    from aeronet.experiments.paired import per_seed_reward

    sel = scenario.train.select
    cand = out / CANDIDATES
    found = sorted(int(p.stem.split("_")[1]) for p in cand.glob("policy_*.pt"))
    snapshots = [it for it in found if it < total]
    if not snapshots:
        return total
    final_policy, final_ckpt = cand / f"policy_{total}.pt", cand / f"checkpoint_{total}.pt"
    shutil.copyfile(out / POLICY, final_policy)
    shutil.copyfile(out / CHECKPOINT, final_ckpt)
    seeds = list(range(sel.seed_start, sel.seed_start + sel.num_seeds))
    table = []
    for it in [*snapshots, total]:
        ro = rollout(
            scenario, "ppo", seeds, planner_params={"policy_path": str(cand / f"policy_{it}.pt")}
        )
        table.append({"iteration": it, "validation_reward": float(per_seed_reward(ro).mean())})
    best = max(table, key=lambda r: (r["validation_reward"], r["iteration"]))["iteration"]
    if best != total:
        ckpt = torch.load(cand / f"checkpoint_{best}.pt", map_location="cpu", weights_only=False)
        ckpt["infos"]["selected_from"] = best
        ckpt["infos"]["iteration"] = total  # training is done: a resume must not retrain
        ckpt["iter"] = total
        _atomic_save(ckpt, out / CHECKPOINT)
        shutil.copyfile(cand / f"policy_{best}.pt", out / POLICY)
    report = {"selected": best, "validation_seeds": [seeds[0], seeds[-1]], "candidates": table}
    (out / SELECTION).write_text(json.dumps(report, indent=1) + "\n")
    return best


def _save(runner: Any, path: Path, iteration: int, curve: list[dict], scenario: Scenario) -> None:
    saved = runner.alg.save()
    saved["iter"] = iteration
    saved["infos"] = {"iteration": iteration, "curve": curve, "config_hash": scenario.config_hash()}
    _atomic_save(saved, path)


def export_policy(runner: Any, path: Path) -> None:
    """TorchScript export of the deterministic actor (observation normaliser included)."""
    model = runner.alg.get_policy().as_jit()
    model.to("cpu")
    scripted = torch.jit.script(model)
    tmp = path.with_suffix(".tmp")
    scripted.save(str(tmp))
    os.replace(tmp, path)


def write_curve(rows: list[dict[str, float]], path: Path) -> None:
    if not rows:
        return
    keys = list(rows[0])
    lines = [",".join(keys)] + [",".join(json.dumps(r.get(k)) for k in keys) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> torch.jit.ScriptModule:
    """The exported TorchScript policy: ``obs (B, D) float32 -> raw action (B, 2)``."""
    return torch.jit.load(str(path), map_location=str(device))


def main(argv: list[str] | None = None) -> int:
    """``python -m aeronet.train SCENARIO --out DIR``: train (or resume) a PPO policy alone.

    Under ``torchrun --nproc_per_node N`` every rank trains on its own GPU through rsl-rl's
    distributed mode (gradients averaged across ranks); rank 0 writes the files.
    """
    import argparse

    from aeronet.config import load_scenario
    from aeronet.errors import AeroNetError

    ap = argparse.ArgumentParser(prog="python -m aeronet.train", description=main.__doc__)
    ap.add_argument("scenario")
    ap.add_argument("--out", required=True, help="folder for checkpoint.pt, policy.pt, curve")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--num-envs", type=int, default=None)
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes that simulate the environments (CPU; the same policy, more cores)",
    )
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario, args.overrides)

        def show(row: dict[str, float]) -> None:
            print(
                f"it {row['iteration']}/{row['total']}  reward/slot {row['slot_reward']:.3f}  "
                f"sum-rate {row['mean_sum_rate_mbps']:.1f} Mbps  ETA {row['eta_s']:.0f} s",
                file=sys.stderr,
                flush=True,
            )

        res = train_policy(
            scenario,
            args.out,
            args.iterations,
            args.num_envs,
            progress=show,
            collect_workers=args.workers,
        )
    except AeroNetError as exc:
        print(f"aeronet: error: {exc}", file=sys.stderr)
        return 2
    print(f"trained {res.iterations} iterations in {res.wall_s:.0f} s -> {res.policy}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
