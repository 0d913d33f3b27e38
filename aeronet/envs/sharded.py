"""An rsl-rl ``VecEnv`` whose environments are simulated by several worker processes.

One training's collection otherwise runs on one core (``train.torch_threads``: a second
intra-op thread barely helps ops of a few thousand elements, and on a busy machine it costs
far more). :class:`ShardedVecEnv` splits the ``E`` environments into ``W`` contiguous
*shards*, each a batched :class:`~aeronet.core.simulator.Simulator` in its own process
(spawned: torch's thread pools do not survive a fork), one torch thread each. Per slot the
parent writes the policy's actions into shared memory, every shard steps its block of
environments at once, and the parent reads the observations, rewards and done flags back
from shared memory; PPO's inference and update stay in the parent.

**The same training, bit for bit.** Shard ``j`` holds the environments with ids
``first_j .. first_j + n_j - 1`` of the one-process batch: its simulator is built with
``first_env_id = first_j``, so its episode seeds are those environments' seeds, and the
simulator is batch-invariant (an environment's trace does not depend on the other
environments in its batch; ``tests/test_sharded.py`` checks both). The parent keeps the one
:class:`~aeronet.envs.vec.EpisodeTracker` over all ``E`` environments, fed the shards'
metrics in environment order, so even the training curve's per-slot means are the
one-process ones. A policy trained with ``W`` workers has the weights of the one trained in
one process (tested).

CPU only: on a GPU one large batch is the way to scale. Not with ``train.warm_start`` (its
teacher rollouts fly a planner on the simulator itself).
"""

from __future__ import annotations

import contextlib
import traceback
from dataclasses import dataclass
from typing import Any

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from aeronet.config import Scenario, load_scenario
from aeronet.core.simulator import Simulator, resolve_device
from aeronet.envs.vec import AeroNetVecEnv, EpisodeTracker, episode_extras
from aeronet.errors import ConfigError

#: Seconds to wait for a shard's start (imports, city, first observations) and for a slot.
_START_TIMEOUT_S = 600.0
_STEP_TIMEOUT_S = 600.0


@dataclass
class _Buffers:
    """The shared-memory tensors of one :class:`ShardedVecEnv` (rows: ``E * U`` policy rows,
    environment-major as in :class:`~aeronet.envs.vec.AeroNetVecEnv`)."""

    actions: torch.Tensor  # (E*U, 2) float32, written by the parent
    obs: torch.Tensor  # (E*U, D) float32
    rewards: torch.Tensor  # (E*U,) float32
    dones: torch.Tensor  # (E*U,) bool
    time_outs: torch.Tensor  # (E*U,) bool
    episode_length: torch.Tensor  # (E*U,) int64
    metrics: torch.Tensor  # (len(EpisodeTracker.KEYS), E) float64, the slot's metrics
    done: torch.Tensor  # (E,) bool, per environment

    @classmethod
    def allocate(cls, num_envs: int, num_uavs: int, obs_dim: int) -> _Buffers:
        rows = num_envs * num_uavs
        bufs = cls(
            actions=torch.zeros(rows, 2, dtype=torch.float32),
            obs=torch.zeros(rows, obs_dim, dtype=torch.float32),
            rewards=torch.zeros(rows, dtype=torch.float32),
            dones=torch.zeros(rows, dtype=torch.bool),
            time_outs=torch.zeros(rows, dtype=torch.bool),
            episode_length=torch.zeros(rows, dtype=torch.int64),
            metrics=torch.zeros(len(EpisodeTracker.KEYS), num_envs, dtype=torch.float64),
            done=torch.zeros(num_envs, dtype=torch.bool),
        )
        for t in vars(bufs).values():
            t.share_memory_()
        return bufs


def shard_sizes(num_envs: int, workers: int) -> list[int]:
    """Environments per shard: ``workers`` contiguous blocks, sizes differing by at most one
    (the first ``num_envs % workers`` one larger)."""
    base, extra = divmod(num_envs, workers)
    return [base + (j < extra) for j in range(workers)]


def _shard_main(
    conn: Any,
    scenario: dict[str, Any],
    num_envs: int,
    first_env_id: int,
    seed: int,
    correction_weight: float,
    threads: int,
    bufs: _Buffers,
) -> None:
    """A shard's process: build its simulator, then answer ``step`` / ``reset`` / ``close``."""
    try:
        torch.set_num_threads(threads)
        sim = Simulator(
            load_scenario(scenario),
            num_envs=num_envs,
            device="cpu",
            seed=seed,
            first_env_id=first_env_id,
        )
        env = AeroNetVecEnv(sim, correction_weight=correction_weight)
        u = sim.num_uavs
        rows = slice(first_env_id * u, (first_env_id + num_envs) * u)
        envs = slice(first_env_id, first_env_id + num_envs)

        def publish() -> None:
            bufs.obs[rows].copy_(env._obs)
            bufs.episode_length[rows].copy_(env.episode_length_buf)

        publish()
        conn.send(("ready", None))
        # As in one process, where rsl-rl's rollout runs under inference mode.
        with torch.inference_mode():
            while True:
                cmd = conn.recv()
                if cmd == "step":
                    rewards, dones, time_outs, metrics, done = env.advance(bufs.actions[rows])
                    bufs.rewards[rows].copy_(rewards)
                    bufs.dones[rows].copy_(dones)
                    bufs.time_outs[rows].copy_(time_outs)
                    for i, k in enumerate(EpisodeTracker.KEYS):
                        bufs.metrics[i, envs].copy_(metrics[k])
                    bufs.done[envs].copy_(done)
                elif cmd == "reset":
                    env.reset()
                elif cmd == "close":
                    break
                else:
                    raise ValueError(f"unknown command {cmd!r}")
                publish()
                conn.send(("ok", None))
    except Exception:  # reported to the parent, which raises it with the shard named
        with contextlib.suppress(BrokenPipeError, OSError):
            conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


class ShardedVecEnv(VecEnv):
    """rsl-rl's ``VecEnv`` over ``workers`` shard processes of one scenario's environments.

    The interface and the numbers of :class:`~aeronet.envs.vec.AeroNetVecEnv` over
    ``Simulator(scenario, num_envs, seed=seed)`` (rows ``e * U + u``, a ``tracker``, resets
    inside :meth:`step`), with the simulation spread over processes. Call :meth:`close` (or use
    it as a context manager) to stop the workers; they are daemons and stop with the parent
    anyway.

    Raises:
        ConfigError: a non-CPU device, ``workers < 1`` or more workers than environments.
    """

    def __init__(
        self,
        scenario: Scenario,
        num_envs: int,
        workers: int,
        seed: int | None = None,
        correction_weight: float = 0.0,
        threads: int = 1,
        cfg: dict[str, Any] | None = None,
    ) -> None:
        if workers < 1:
            raise ConfigError(f"collection workers must be >= 1, got {workers}")
        if workers > num_envs:
            raise ConfigError(
                f"{workers} collection workers for {num_envs} environments: at most one "
                "worker per environment"
            )
        device = resolve_device(scenario.device)
        if device.type != "cpu":
            raise ConfigError(
                f"collection workers run on the CPU, but the scenario's device is {device}: on a "
                "GPU, scale train.num_envs instead"
            )
        # The rows' width needs the observer; everything else is the scenario's.
        self.obs_dim = Simulator(scenario, num_envs=1, device="cpu").obs_dim
        self.num_uavs = scenario.uav.count
        self.num_envs = num_envs * self.num_uavs
        self.num_actions = 2
        self.max_episode_length = scenario.world.horizon_slots
        self.device = torch.device("cpu")
        self.cfg = cfg or {"scenario": scenario.name}
        self.tracker = EpisodeTracker(num_envs, self.device)
        self.sizes = shard_sizes(num_envs, workers)
        self._bufs = _Buffers.allocate(num_envs, self.num_uavs, self.obs_dim)
        self.episode_length_buf = self._bufs.episode_length.clone()
        seed = scenario.seed if seed is None else seed
        ctx = torch.multiprocessing.get_context("spawn")
        self._procs: list[Any] = []
        self._conns: list[Any] = []
        self._first: list[int] = []
        first = 0
        data = scenario.to_dict()
        try:
            for n in self.sizes:
                parent, child = ctx.Pipe()
                args = (child, data, n, first, seed, correction_weight, threads, self._bufs)
                proc = ctx.Process(target=_shard_main, args=args, daemon=True)
                proc.start()
                child.close()
                self._procs.append(proc)
                self._conns.append(parent)
                self._first.append(first)
                first += n
            self._gather("ready", _START_TIMEOUT_S)
        except BaseException:
            self.close()
            raise
        self.episode_length_buf.copy_(self._bufs.episode_length)

    # -- the workers -----------------------------------------------------------------------
    def _shard_name(self, j: int) -> str:
        a = self._first[j]
        return f"collection worker {j} (environments {a}..{a + self.sizes[j] - 1})"

    def _died(self, j: int) -> RuntimeError:
        """The error for shard ``j``'s death (all workers are stopped first)."""
        self._procs[j].join(timeout=5)
        code = self._procs[j].exitcode
        self.close()
        return RuntimeError(f"{self._shard_name(j)} died (exit code {code})")

    def _gather(self, expect: str, timeout_s: float) -> None:
        """Wait for every shard's answer; a shard's error or death is raised, naming it."""
        for j, conn in enumerate(self._conns):
            try:
                if not conn.poll(timeout_s):
                    self.close()
                    raise RuntimeError(f"{self._shard_name(j)}: no answer in {timeout_s:.0f} s")
                kind, payload = conn.recv()
            except (EOFError, OSError):
                raise self._died(j) from None
            if kind == "error":
                self.close()
                raise RuntimeError(f"{self._shard_name(j)} failed:\n{payload}")
            if kind != expect:  # pragma: no cover - a protocol error
                self.close()
                raise RuntimeError(f"{self._shard_name(j)}: expected {expect!r}, got {kind!r}")

    def _command(self, cmd: str) -> None:
        if not self._conns:
            raise RuntimeError("the collection workers are closed")
        for j, conn in enumerate(self._conns):
            try:
                conn.send(cmd)
            except OSError:  # BrokenPipeError: the worker is gone
                raise self._died(j) from None
        self._gather("ok", _STEP_TIMEOUT_S)
        self.episode_length_buf.copy_(self._bufs.episode_length)

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        for conn in self._conns:
            with contextlib.suppress(BrokenPipeError, OSError):
                conn.send("close")
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []

    def __enter__(self) -> ShardedVecEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at shutdown the daemons go with the parent
            self.close()

    # -- rsl-rl's VecEnv -------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        obs = self._bufs.obs.clone()
        return TensorDict(
            {"policy": obs, "critic": obs}, batch_size=[self.num_envs], device=self.device
        )

    def reset(self) -> TensorDict:
        self._command("reset")
        return self.get_observations()

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """``actions (E*U, 2)`` raw policy outputs -> obs, rewards ``(E*U,)``, dones, extras
        (those of :meth:`AeroNetVecEnv.step`)."""
        self._bufs.actions.copy_(actions.reshape(self.num_envs, 2))
        self._command("step")
        b = self._bufs
        # The tracker reads the metrics and done flags now; what is returned outlives the slot.
        metrics = {k: b.metrics[i] for i, k in enumerate(EpisodeTracker.KEYS)}
        extras = episode_extras(self.tracker, metrics, b.done, b.time_outs.clone())
        return self.get_observations(), b.rewards.clone(), b.dones.clone(), extras
