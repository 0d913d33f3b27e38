"""A plain single-environment Python/numpy implementation of the world step (the baseline).

This is how a peer UAV-RL environment is typically written: one world per object, numpy for
the arithmetic (vectorised over the buildings, and over users x buildings for the LoS),
Python loops over movers and their retries. It does the same work per slot as
``Simulator.move_world`` + LoS + channel (``benchmarks/bench_world.py``), for one world:

- the UAV's displacement clipped to ``v_max dt``, reflected at the walls, rejected (with
  ``retries`` shorter retries in golden-ratio directions) if its path crosses a building at
  least ``H`` tall;
- RPGM: each RP and each user draws a step ``U[0, v dt]`` and a heading; members aim at their
  RP's reflected new position plus their offset (+ walk step), pulled back onto the ``d_g``
  circle or leaving with ``p_leave``; individuals walk; every mover is reflected and rejected
  by any building (retries as above); individuals within ``d_g`` of an RP join with
  ``p_join``;
- exact geometric LoS of every link (slab test against every building box, cut at the roof);
- path loss ``beta_0 d^-alpha`` and Rician (LoS) / Rayleigh (NLoS) fading power.

It draws from ``numpy.random.Generator`` (not the simulator's counter-based hash), so its
trajectories are not the simulator's; its cost per slot is what is compared. Buildings are
taken as axis-aligned boxes (exact for the P.1410 grid city).
"""

from __future__ import annotations

import math

import numpy as np

_PHI = 0.6180339887498949


class NumpyWorld:
    """One world of the paper scenario (see the module docstring)."""

    def __init__(self, scenario, boxes: np.ndarray, heights: np.ndarray, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.area = np.asarray(scenario.world.area_m, dtype=float)
        self.boxes = boxes  # (P, 4) x_lo, y_lo, x_hi, y_hi
        self.heights = heights
        self.H = scenario.uav.altitude_m
        self.uav_step = scenario.uav.speed_max_mps * scenario.world.dt_s
        mob = scenario.users.mobility.params
        self.user_step = mob.get("speed_max_mps", 2.0) * scenario.world.dt_s
        memb = mob.get("membership", {}).get("params", {})
        self.radius = memb.get("radius_m", 20.0)
        self.p_join, self.p_leave = memb.get("p_join", 0.5), memb.get("p_leave", 0.5)
        self.retries, self.shrink = 8, 0.5
        # The channel constants are the rician_rayleigh plugin's params (its defaults if unset).
        from aeronet.registry import registry

        _, ch = registry("channel").resolve(scenario.channel.model)
        self.beta0 = 10 ** (ch.beta0_db / 10)
        self.alpha_los, self.alpha_nlos = ch.alpha_los, ch.alpha_nlos
        self.kappa = 10 ** (ch.kappa_db / 10)
        u = scenario.users
        self.num_groups, self.group_size, self.num_users = u.num_groups, u.group_size, u.num_users
        self.rp = np.array([self._free_point() for _ in range(self.num_groups)])
        self.group = np.full(self.num_users, -1)
        self.users = np.zeros((self.num_users, 2))
        for k in range(self.num_users):
            if k < self.num_groups * self.group_size:
                self.group[k] = k // self.group_size
                self.users[k] = self._free_point(self.rp[self.group[k]], 10.0)
            else:
                self.users[k] = self._free_point()
        self.uav = self.users.mean(0)

    # -- geometry ------------------------------------------------------------------------
    def _inside(self, p: np.ndarray, min_h: float = -math.inf) -> bool:
        for (x0, y0, x1, y1), h in zip(self.boxes, self.heights):
            if h >= min_h and x0 <= p[0] <= x1 and y0 <= p[1] <= y1:
                return True
        return False

    def _free_point(self, centre: np.ndarray | None = None, spread: float = 0.0) -> np.ndarray:
        for _ in range(1000):
            if centre is None:
                p = self.rng.uniform(0, 1, 2) * self.area
            else:
                p = np.clip(centre + self.rng.uniform(-spread, spread, 2), 0, self.area)
            if not self._inside(p):
                return p
        return centre if centre is not None else np.zeros(2)

    def _segment_hits(self, a: np.ndarray, b: np.ndarray, min_h: float) -> bool:
        """Slab test of segment ``a -> b`` against every box (numpy over the buildings)."""
        d = b - a
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(d == 0, 1e-20, d)
            t0 = (self.boxes[:, :2] - a) * inv  # (P, 2)
            t1 = (self.boxes[:, 2:] - a) * inv
        lo = np.maximum(np.minimum(t0, t1).max(1), 0.0)
        hi = np.minimum(np.maximum(t0, t1).min(1), 1.0)
        return bool(np.any((lo <= hi) & (self.heights >= min_h)))

    def _reflect(self, p: np.ndarray) -> np.ndarray:
        """Fold ``p`` into the area (at most one reflection per axis)."""
        p = np.clip(p, -self.area, 2 * self.area)
        out = np.abs(p)
        return np.where(out > self.area, 2 * self.area - out, out)

    def _move(self, x: np.ndarray, step: np.ndarray, min_h: float) -> np.ndarray:
        """One mover: reflect, reject by buildings, retry shorter in new directions."""
        length = math.hypot(step[0], step[1])
        u = self.rng.uniform()
        for r in range(self.retries + 1):
            if r == 0:
                s = step
            else:
                theta = 2 * math.pi * ((u + (r - 1) * _PHI) % 1.0)
                ln = length * self.shrink**r
                s = np.array([ln * math.cos(theta), ln * math.sin(theta)])
            end = self._reflect(x + s)
            if not self._segment_hits(x, end, min_h):
                return end
        return x

    # -- one slot ------------------------------------------------------------------------
    def step(self, displacement: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = math.hypot(displacement[0], displacement[1])
        if n > self.uav_step:
            displacement = displacement * (self.uav_step / n)
        self.uav = self._move(self.uav, displacement, self.H)
        # RPs and users: proposals, leave, move, join
        rp_aim, rp_new = [], []
        for g in range(self.num_groups):
            ln, th = self.rng.uniform(0, self.user_step), self.rng.uniform(0, 2 * math.pi)
            s = np.array([ln * math.cos(th), ln * math.sin(th)])
            rp_aim.append(self._reflect(self.rp[g] + s))
            rp_new.append(self._move(self.rp[g], s, -math.inf))
        was_individual = self.group < 0
        for k in range(self.num_users):
            ln, th = self.rng.uniform(0, self.user_step), self.rng.uniform(0, 2 * math.pi)
            walk = np.array([ln * math.cos(th), ln * math.sin(th)])
            g = self.group[k]
            if g >= 0:
                offset = self.users[k] - self.rp[g] + walk
                dist = math.hypot(offset[0], offset[1])
                if dist > self.radius and self.rng.uniform() < self.p_leave:
                    self.group[k] = -1
                else:
                    if dist > self.radius:
                        offset *= self.radius / dist
                    walk = rp_aim[g] + offset - self.users[k]
                    n = math.hypot(walk[0], walk[1])
                    if n > 2 * self.user_step:
                        walk *= 2 * self.user_step / n
            self.users[k] = self._move(self.users[k], walk, -math.inf)
        self.rp = np.array(rp_new).reshape(self.num_groups, 2)
        for k in range(self.num_users):
            if was_individual[k] and self.group[k] < 0 and self.num_groups:
                d = np.hypot(*(self.rp - self.users[k]).T)
                g = int(d.argmin())
                if d[g] <= self.radius and self.rng.uniform() < self.p_join:
                    self.group[k] = g
        # radio: LoS of every link (numpy over users x buildings), path loss, fading
        q = np.array([self.uav[0], self.uav[1], self.H])
        w = np.concatenate([self.users, np.zeros((self.num_users, 1))], 1)
        d = q - w  # (K, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(d[:, :2] == 0, 1e-20, d[:, :2])  # (K, 2)
            t0 = (self.boxes[None, :, :2] - w[:, None, :2]) * inv[:, None]  # (K, P, 2)
            t1 = (self.boxes[None, :, 2:] - w[:, None, :2]) * inv[:, None]
        top = (self.heights[None] - w[:, 2:]) / d[:, 2:]  # (K, P): the link is below the roof
        lo = np.maximum(np.minimum(t0, t1).max(-1), 0.0)
        hi = np.minimum(np.minimum(np.maximum(t0, t1).min(-1), top), 1.0)
        los = ~np.any(lo <= hi, 1)
        dist = np.maximum(1.0, np.sqrt((d * d).sum(1)))
        gain = self.beta0 * dist ** -np.where(los, self.alpha_los, self.alpha_nlos)
        fading = np.empty(self.num_users)
        mu, s = math.sqrt(self.kappa / (self.kappa + 1)), math.sqrt(0.5 / (self.kappa + 1))
        for k in range(self.num_users):  # per-link draws, as a per-user channel object would
            if los[k]:
                fading[k] = (mu + s * self.rng.normal()) ** 2 + (s * self.rng.normal()) ** 2
            else:
                fading[k] = self.rng.exponential()
        return los, gain, fading
