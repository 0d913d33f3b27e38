"""The one-step look-ahead map: the expected reward of candidate UAV moves.

Shared by the greedy planner (which flies the best candidate) and the learned planner's
observation (which sees the whole map). A candidate is the hover point or one of
``num_directions`` headings at each of ``step_fractions`` of ``v_max * dt``. Each candidate
world is scored with the scenario's LoS model, an allocator (the scenario's own, or a cheaper
stand-in such as ``equal``) and the reward plugin, at mean CSI (``E|g|^2 = 1``) and with the
users held at their current positions (their next move is unknown). With several UAVs, UAV u's
candidates move u alone, the others held still, and are scored on the *sum* of all UAVs'
rewards (the task is cooperative).

Step fractions above 1 are a view beyond one slot: such a candidate is not reachable in one
move, and ``best_move(pursue_far=True)`` (the ``greedy_far`` planner's rule) flies toward it at
full speed when it is the best open one.

Why this exists: eq. (13) gives the policy positions only, and positions do not tell it where
the city's buildings open or block the links. The map is what a base station can compute from
its own radio model; measured, it is the information an MLP policy lacks (SPEC section 5).
"""

from __future__ import annotations

import math
from typing import Any

import torch

from aeronet.core.kinematics import clip_to_disc
from aeronet.interfaces import ChannelSample

#: Salt of the look-ahead's RNG: a statistical LoS draw in a candidate world must never peek at
#: the world's own draw for the slot.
LOOKAHEAD_SALT = 0x6EED


def candidate_offsets(
    num_directions: int,
    step_fractions: tuple[float, ...],
    step_max_m: float,
    dtype: torch.dtype,
    device: torch.device,
) -> torch.Tensor:
    """``(C, 2)`` displacements [m]: hover first, then ``num_directions`` headings (from +x,
    counter-clockwise) at each step fraction in order; ``C = 1 + D * len(step_fractions)``."""
    angles = torch.arange(num_directions, dtype=dtype) * (2 * math.pi / num_directions)
    unit = torch.stack([torch.cos(angles), torch.sin(angles)], -1)  # (D,2)
    offsets = [torch.zeros(1, 2, dtype=dtype)]
    offsets += [unit * f * step_max_m for f in step_fractions]
    return torch.cat(offsets, 0).to(device)


def candidates_draw(sim: Any) -> bool:
    """Whether a candidate world's links may draw from the RNG: unless the LoS model declares
    ``draws = False`` and the channel has a ``large_scale_gain`` that declares
    ``large_scale_draws = False`` (a plugin that says nothing is assumed to draw)."""
    los_draws = getattr(sim.los_model, "draws", True)
    channel = sim.channel
    gain_draws = getattr(channel, "large_scale_draws", True) or not hasattr(
        channel, "large_scale_gain"
    )
    return bool(los_draws or gain_draws)


class LookaheadMemo:
    """The maps scored for a simulator's current state, for several planners of one batch.

    A joint rollout (:func:`aeronet.experiments.evaluate.rollout_joint`) flies several
    planners side by side in one simulator, each on its own block of environments, and every
    planner that looks ahead (``ppo``'s observation, ``greedy``, ``greedy_far``) scores the
    whole batch. With the memo set on the simulator (``sim.lookahead_memo``) the first map of
    a slot is computed once and the others are read from it. The same candidates (bit for
    bit, in the same order) always take the stored map. With ``subsets`` (only when the
    candidate worlds draw nothing: :func:`candidates_draw`) a candidate set that is a subset
    of a stored one, in any order, takes those columns: a candidate's score depends on its own
    world alone, but a statistical LoS draw also depends on the candidate's place in the map.
    Only the owner of the memo knows when the state changes: it calls :meth:`clear` before
    every slot's planners act.
    """

    def __init__(self, subsets: bool = False) -> None:
        self.subsets = subsets
        self._maps: list[tuple[torch.Tensor, Any, torch.Tensor, torch.Tensor]] = []

    def clear(self) -> None:
        """Forget every map (the simulator's state changed)."""
        self._maps.clear()

    def get(
        self, offsets: torch.Tensor, allocator: Any
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(score, blocked)`` of ``offsets (C, 2)`` from a stored map of the same allocator
        with the same candidates (or, with ``subsets``, candidates that include them all),
        else None."""
        for stored, alloc, score, blocked in self._maps:
            if alloc is not allocator:
                continue
            if stored.shape == offsets.shape and torch.equal(stored, offsets):
                return score, blocked
            if not self.subsets:
                continue
            same = (offsets[:, None, :] == stored[None]).all(-1)  # (C, C_stored)
            if bool(same.any(1).all()):
                cols = same.to(torch.uint8).argmax(1)  # the first equal stored candidate
                return score.index_select(-1, cols), blocked.index_select(-1, cols)
        return None

    def put(
        self, offsets: torch.Tensor, allocator: Any, score: torch.Tensor, blocked: torch.Tensor
    ) -> None:
        self._maps.append((offsets, allocator, score, blocked))


class Lookahead:
    """Scores the candidate moves of every UAV of a simulator.

    Args:
        sim: the :class:`~aeronet.core.simulator.Simulator` whose current state is scored.
        offsets: ``(C, 2)`` candidate displacements [m] (see :func:`candidate_offsets`).
        allocator: the allocator used in the candidate worlds; None = the scenario's own.
    """

    def __init__(self, sim: Any, offsets: torch.Tensor, allocator: Any | None = None) -> None:
        self.sim = sim
        self.offsets = offsets
        self.allocator = allocator

    @property
    def num_candidates(self) -> int:
        return int(self.offsets.shape[0])

    def scores(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(score (E,U,C), blocked (E,U,C) bool)`` of the simulator's current state.

        ``score[e, u, c]``: the summed reward of all UAVs when UAV u moves by ``offsets[c]``
        (clipped to the area) and the others hover. ``blocked``: that move's chord crosses a
        building at least as tall as the flight altitude (the motion rule would refuse it).

        Only the moving UAV's links are new in a candidate world: LoS and path loss are
        computed for the ``U * C`` candidate positions once, and for the others' current
        positions once, then combined; association, allocation and reward run per world.
        With ``sim.lookahead_memo`` set (:class:`LookaheadMemo`), a map of this slot that holds
        these candidates is read instead of scored again.
        """
        memo = getattr(self.sim, "lookahead_memo", None)
        if memo is not None:
            hit = memo.get(self.offsets, self.allocator)
            if hit is not None:
                return hit
        score, blocked = self._score()
        if memo is not None:
            memo.put(self.offsets, self.allocator, score, blocked)
        return score, blocked

    def _score(self) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`scores`, computed."""
        sim = self.sim
        e, u, k = sim.num_envs, sim.num_uavs, sim.num_users
        c = self.num_candidates
        base = sim.uav_xy_m  # (E,U,2)
        users = sim.mob.user_xy_m  # (E,K,2)
        area = torch.tensor(sim.area_m, dtype=sim.dtype, device=sim.device)
        moved = base[:, :, None, :] + self.offsets[None, None]  # (E,U,C,2)
        moved = torch.minimum(torch.maximum(moved, torch.zeros_like(area)), area)
        rng = sim.rng.fork(LOOKAHEAD_SALT)
        # mean CSI: no fading is drawn in a candidate world
        los_m, ch_m = sim.links(moved.reshape(e, u * c, 2), users, rng, fading=False)
        gain_m = ch_m.pathloss_gain.reshape(e, u, c, k)
        los_m = los_m.reshape(e, u, c, k)
        # Candidate worlds (E, U_moving, C, U, ...): UAV j moved by offset c, the others still.
        eye = torch.eye(u, dtype=torch.bool, device=sim.device)[None, :, None, :]  # (1,U,1,U)
        cand = torch.where(eye[..., None], moved[:, :, :, None, :], base[:, None, None])
        rows = e * u * c
        users_r = users[:, None].expand(e, u * c, k, 2).reshape(rows, k, 2)
        reuse = None
        if u == 1:
            gain, los = gain_m[:, :, :, None], los_m[:, :, :, None]  # (E,1,C,1,K)
        else:
            los_0, ch_0 = sim.links(base, users, rng, fading=False)  # (E,U,K)
            gain = torch.where(
                eye[..., None], gain_m[:, :, :, None], ch_0.pathloss_gain[:, None, None]
            )
            los = torch.where(eye[..., None], los_m[:, :, :, None], los_0[:, None, None])
            # The cells of the UAVs held still keep the hovering world's allocation where
            # their users stay theirs: most of the U * C * U cells need no allocation at all.
            hover = sim.serve(
                los_0,
                ch_0,  # fading_power = 1: mean CSI
                base,
                users,
                csi="mean",
                allocator=self.allocator,
            )
            moving = eye.expand(e, u, c, u).reshape(rows, u)
            reuse = (hover, moving, u * c)
        gain = gain.reshape(rows, u, k)
        sample = ChannelSample(pathloss_gain=gain, fading_power=torch.ones_like(gain))
        cand = cand.reshape(rows, u, 2)
        radio = sim.serve(
            los.reshape(rows, u, k),
            sample,
            cand,
            users_r,
            csi="mean",
            allocator=self.allocator,
            reuse=reuse,
        )
        disp = cand - base.repeat_interleave(u * c, 0)
        score = sim.reward_model(sim.outcome(radio, disp, cand)).sum(-1).reshape(e, u, c)
        blocked = sim.city.segment_blocked(
            base.repeat_interleave(c, 1).reshape(e, u * c, 2),
            (base[:, :, None] + self.offsets[None, None]).reshape(e, u * c, 2),
            sim.world.altitude_m,
        ).reshape(e, u, c)
        return score, blocked

    @staticmethod
    def best_index(score: torch.Tensor, closed: torch.Tensor) -> torch.Tensor:
        """``(E, U)`` the index of the best candidate not ``closed`` (hover, index 0, when
        every candidate is closed)."""
        return torch.where(closed, torch.full_like(score, -float("inf")), score).argmax(-1)

    def best_move(
        self, score: torch.Tensor, blocked: torch.Tensor, pursue_far: bool = False
    ) -> torch.Tensor:
        """``(E, U, 2)`` the look-ahead's decision as a displacement / ``step_max_m``; hover
        when no candidate is open.

        ``pursue_far=False``: the best reachable candidate (step at most ``step_max_m``, not
        blocked). ``pursue_far=True``: the best open candidate of the whole map, a farther one
        (step fraction > 1, a view beyond one slot) pursued along its open chord at full speed
        (clipped to one step), as the greedy planner flies the same candidates. For a map
        within one step both are the same move.
        """
        closed = blocked
        if not pursue_far:
            reach = self.offsets.norm(dim=-1) <= self.sim.step_max_m * (1 + 1e-6)  # (C,)
            closed = closed | ~reach
        move = self.offsets[self.best_index(score, closed)]
        if pursue_far:
            move = clip_to_disc(move, self.sim.step_max_m)
        return move / self.sim.step_max_m

    def map_features(self, score: torch.Tensor, blocked: torch.Tensor) -> torch.Tensor:
        """``(E, U, C - 1)`` the observation form of ``scores()``: each moving candidate's
        score minus hovering's; a blocked candidate takes the worst unblocked value of its row,
        so it never looks attractive and never stretches the observation normaliser."""
        rel = score[..., 1:] - score[..., :1]
        bad = blocked[..., 1:]
        big = torch.finfo(rel.dtype).max
        worst = torch.where(bad, torch.full_like(rel, big), rel).amin(-1, keepdim=True)
        worst = torch.where(torch.isfinite(worst) & (worst < big), worst, torch.zeros_like(worst))
        worst = worst.clamp(max=0.0)
        return torch.where(bad, worst.expand_as(rel), rel)
