"""Warm start from demonstrations: behaviour cloning of a teacher planner before PPO.

An option (``train.warm_start.planner``), off by default. The teacher (e.g. ``greedy``) flies
the training simulator's worlds for ``slots`` slots; the actor's mean is regressed onto the
teacher's displacement in units of ``v_max * dt`` (the raw-action scale of
:func:`aeronet.envs.actions.action_to_displacement`), and the critic onto the discounted
returns of those rollouts, so PPO's first advantages are not noise. PPO then trains the final
policy as usual: the planner called ``ppo`` stays a PPO policy trained with rsl-rl-lib, and
reports give the numbers with and without the warm start.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from aeronet.config import TrainConfig


def collect_demonstrations(
    env: Any, planner: str, slots: int, gamma: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Fly ``planner`` on every world of ``env.sim`` for ``slots`` slots from a reset.

    Returns ``obs (N, D)`` float32, ``action (N, 2)`` the teacher's raw action (displacement /
    ``v_max * dt``) and ``ret (N,)`` discounted returns (``gamma``; an episode's return is
    bootstrapped with 0 at its end), ``N = slots * E * U`` rows in the adapter's row order.
    """
    from aeronet.planners.base import make_planner

    sim = env.sim
    teacher = make_planner(planner, sim)
    obs_rows, act_rows, rew_rows, done_rows = [], [], [], []
    sim.reset()
    teacher.reset(torch.ones(sim.num_envs, dtype=torch.bool, device=sim.device))
    with torch.no_grad():
        for _ in range(slots):
            obs_rows.append(sim.observations().reshape(-1, sim.obs_dim).to(torch.float32))
            act = teacher.act()  # (E,U,2) m
            act_rows.append((act / sim.step_max_m).reshape(-1, 2).to(torch.float32))
            res = sim.step(act)
            done = res.terminated | res.truncated
            rew_rows.append(res.reward.reshape(-1).to(torch.float32))
            done_rows.append(done.repeat_interleave(sim.num_uavs))
            if bool(done.any()):
                sim.reset(done)
                teacher.reset(done)
    rew, done = torch.stack(rew_rows), torch.stack(done_rows)  # (T, R)
    ret = torch.zeros_like(rew)
    running = torch.zeros_like(rew[0])
    for t in range(rew.shape[0] - 1, -1, -1):
        running = rew[t] + gamma * running * (~done[t]).to(rew.dtype)
        ret[t] = running
    sim.reset()
    return torch.cat(obs_rows), torch.cat(act_rows), ret.reshape(-1)


def warm_start(runner: Any, train: TrainConfig) -> dict[str, float]:
    """Behaviour-clone ``train.warm_start.planner`` into the runner's actor (and critic).

    Returns the final losses ``{"bc_actor_mse", "bc_critic_mse", "bc_rows"}``.
    """
    cfg = train.warm_start
    assert cfg.planner is not None
    env = runner.env
    obs, target, ret = collect_demonstrations(env, cfg.planner, cfg.slots, train.gamma)
    alg = runner.alg
    actor, critic = alg.actor, alg.critic
    batch = TensorDict({"policy": obs, "critic": obs}, batch_size=[obs.shape[0]])
    actor.update_normalization(batch)
    critic.update_normalization(batch)
    params = list(actor.parameters()) + (list(critic.parameters()) if cfg.critic else [])
    opt = torch.optim.Adam(params, lr=cfg.learning_rate)
    gen = torch.Generator(device="cpu").manual_seed(train.seed)
    n = obs.shape[0]
    size = max(1, n // cfg.mini_batches)
    a_loss = c_loss = torch.zeros(())
    actor.train()
    critic.train()
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen).to(obs.device)
        for i in range(0, n, size):
            idx = perm[i : i + size]
            mb = batch[idx]
            a_loss = ((actor(mb) - target[idx]) ** 2).sum(-1).mean()
            loss = a_loss
            if cfg.critic:
                c_loss = ((critic(mb).squeeze(-1) - ret[idx]) ** 2).mean()
                loss = loss + c_loss
            opt.zero_grad()
            loss.backward()
            opt.step()
    return {
        "bc_actor_mse": float(a_loss.detach()),
        "bc_critic_mse": float(c_loss.detach()),
        "bc_rows": float(n),
    }
