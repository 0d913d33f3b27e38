"""Trained policies cached by configuration: one folder per hash of everything training sees.

The key covers every section that changes the world or the learner (not the name, the
description, the evaluation or the studies), so a policy is reused only for an identical
training problem. Training writes into the cache folder itself, so an interrupted run resumes
from that folder's last checkpoint when started again.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

from aeronet.config import Scenario
from aeronet.train import CHECKPOINT, POLICY, train_policy

#: One training request: the scenario, its iterations (None: the scenario's) and the policy it
#: fine-tunes from (None: from scratch).
Request = tuple[Scenario, "int | None", "str | Path | None"]

#: Sections of the scenario that do not change what is learned.
_NOT_TRAINING = ("name", "description", "evaluation", "studies")


def default_cache_dir() -> Path:
    env = os.environ.get("AERONET_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "aeronet"


def training_key(
    scenario: Scenario, iterations: int | None = None, init_from: str | Path | None = None
) -> str:
    data = {k: v for k, v in scenario.to_dict().items() if k not in _NOT_TRAINING}
    if iterations is not None:
        data["train"]["iterations"] = iterations
    if init_from is not None:  # a fine-tune depends on the policy it starts from
        data["init_from"] = Path(init_from).parent.name
    data["train"].pop("save_interval", None)  # checkpoint cadence does not change the policy
    blob = json.dumps(data, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


class PolicyCache:
    """Train-or-reuse policies for scenario variants."""

    def __init__(
        self,
        root: Path | None = None,
        progress: Callable[[str, dict], None] | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()
        self.progress = progress
        self.log = log or (lambda _msg: None)

    def folder(
        self, scenario: Scenario, iterations: int | None = None, init_from: Path | None = None
    ) -> Path:
        return self.root / "policies" / training_key(scenario, iterations, init_from)

    def is_trained(self, scenario: Scenario, iterations: int | None = None) -> bool:
        return (self.folder(scenario, iterations) / "complete.json").is_file()

    def policy_for(
        self,
        scenario: Scenario,
        iterations: int | None = None,
        init_from: str | Path | None = None,
    ) -> Path:
        """``policy.pt`` for exactly this training problem (trained now if not cached).

        ``init_from``: a ``policy.pt`` or ``checkpoint.pt`` in a cache folder to fine-tune
        from (its folder's ``checkpoint.pt`` is loaded).
        """
        init_ckpt = _checkpoint_of(init_from)
        folder = self.folder(scenario, iterations, init_ckpt)
        done = folder / "complete.json"
        if done.is_file() and (folder / POLICY).is_file():
            self.log(f"policy cache hit: {folder}")
            return folder / POLICY
        folder.mkdir(parents=True, exist_ok=True)
        resumed = (folder / CHECKPOINT).is_file()
        self.log(f"training PPO into {folder}" + (" (resuming from checkpoint)" if resumed else ""))
        label = scenario.name

        def on_iteration(row: dict) -> None:
            if self.progress is not None:
                self.progress(label, row)

        result = train_policy(
            scenario, folder, iterations=iterations, progress=on_iteration, init_from=init_ckpt
        )
        done.write_text(
            json.dumps(
                {"iterations": result.iterations, "wall_s": result.wall_s, "key": folder.name}
            )
        )
        return folder / POLICY

    def train_side_by_side(self, requests: Sequence[Request], workers: int) -> int:
        """Train the requests not yet in the cache in ``workers`` processes at once; returns
        how many were trained. Each is then a cache hit of :meth:`policy_for`.

        Training is seeded and runs with the scenario's ``train.torch_threads`` in whichever
        process it runs, so a policy trained here is the one :meth:`policy_for` would train:
        the same weights bit for bit (tested). This only uses the cores that one training
        leaves idle. Requests must not depend on each other (a fine-tune's parent must
        already be trained).
        """
        todo: dict[Path, Request] = {}
        for sc, it, init in requests:
            folder = self.folder(sc, it, _checkpoint_of(init))
            if not (folder / "complete.json").is_file():
                todo.setdefault(folder, (sc, it, init))
        if workers <= 1 or len(todo) <= 1:
            return 0  # policy_for trains it (or them) in this process
        # Longest first (a rough cost: iterations x rows x users), so that the longest
        # training does not start last and end alone.
        jobs = sorted(todo.values(), key=_training_cost, reverse=True)
        self.log(f"training {len(jobs)} PPO policies side by side ({workers} processes)")
        # spawn: torch's thread pools do not survive fork reliably.
        ctx = get_context("spawn")
        with ProcessPoolExecutor(min(workers, len(todo)), mp_context=ctx) as pool:
            futures = [pool.submit(_train_in_worker, self.root, *req) for req in jobs]
            for fut in as_completed(futures):
                self.log(f"trained side by side: {fut.result()}")
        return len(jobs)


def _checkpoint_of(init_from: str | Path | None) -> Path | None:
    """The ``checkpoint.pt`` a fine-tune starts from: the one beside ``init_from``."""
    return Path(init_from).parent / CHECKPOINT if init_from is not None else None


def _training_cost(request: Request) -> float:
    """A rough relative cost of a training request (for scheduling only)."""
    sc, it, _ = request
    steps = (it if it is not None else sc.train.iterations) * sc.train.num_envs
    return float(steps * sc.train.num_steps_per_env * sc.users.num_users * sc.uav.count)


def _train_in_worker(
    root: Path, scenario: Scenario, iterations: int | None, init_from: str | Path | None
) -> Path:
    """A worker's share of :meth:`PolicyCache.train_side_by_side`."""
    return PolicyCache(root).policy_for(scenario, iterations, init_from=init_from)
