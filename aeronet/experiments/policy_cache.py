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
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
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
        """The cache folder of a training request; ``init_from``, a fine-tune's parent
        ``policy.pt`` or ``checkpoint.pt``, enters the key by its folder's name."""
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
        leaves idle.

        A fine-tune may start from another request's policy: it waits for that one (the
        requests form a forest, scheduled as one). Of the trainings ready to start, the one
        with the longest chain of work ahead of it starts first (a rough cost: iterations x
        rows x users, its own plus its longest line of fine-tunes), so that the longest work
        does not start last and end alone.

        Raises:
            ValueError: a fine-tune's parent is neither trained nor requested.
        """
        todo: dict[Path, Request] = {}
        for sc, it, init in requests:
            folder = self.folder(sc, it, init)
            if not (folder / "complete.json").is_file():
                todo.setdefault(folder, (sc, it, init))
        if workers <= 1 or len(todo) <= 1:
            return 0  # policy_for trains it (or them) in this process
        waits_for = _parents(todo)
        children: dict[Path, list[Path]] = {f: [] for f in todo}
        for f, parent in waits_for.items():
            children[parent].append(f)
        chain: dict[Path, float] = {}

        def chain_cost(f: Path) -> float:  # its own cost plus its longest line of fine-tunes
            if f not in chain:
                chain[f] = _training_cost(todo[f]) + max(map(chain_cost, children[f]), default=0.0)
            return chain[f]

        ready = [f for f in todo if f not in waits_for]
        self.log(f"training {len(todo)} PPO policies side by side ({workers} processes)")
        # spawn: torch's thread pools do not survive fork reliably.
        ctx = get_context("spawn")
        with ProcessPoolExecutor(min(workers, len(todo)), mp_context=ctx) as pool:
            running: dict[Future, Path] = {}
            finished = 0
            while ready or running:
                while ready and len(running) < workers:
                    f = max(ready, key=chain_cost)  # the first of equals: deterministic
                    ready.remove(f)
                    running[pool.submit(_train_in_worker, self.root, *todo[f])] = f
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    f = running.pop(fut)
                    path = fut.result()
                    finished += 1
                    self.log(f"trained side by side ({finished}/{len(todo)}): {path}")
                    ready += children[f]
        return len(todo)


def _parents(todo: dict[Path, Request]) -> dict[Path, Path]:
    """``{fine-tune folder: parent folder}`` for the fine-tunes of ``todo`` whose parent is
    itself in ``todo`` (to be trained first). ValueError for a parent nobody trains."""
    out = {}
    for folder, (_sc, _it, init) in todo.items():
        if init is None:
            continue
        parent = Path(init).parent
        if parent in todo:
            out[folder] = parent
        elif not (parent / "complete.json").is_file():
            raise ValueError(
                f"the fine-tune {folder.name} starts from {init}, which is neither trained nor "
                "among the requests"
            )
    return out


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
