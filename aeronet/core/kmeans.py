"""Batched k-means of user positions (the UAVs' initial positions, q[1] in Algorithm 2)."""

from __future__ import annotations

import torch


def kmeans(points: torch.Tensor, k: int, iterations: int = 20) -> torch.Tensor:
    """Cluster centres of ``points (E, K, 2)`` -> ``(E, k, 2)``, deterministic.

    Initialisation is farthest-point traversal from the user nearest the centroid (no random
    draw, so the UAV start is a pure function of the user positions), then a fixed number of
    Lloyd iterations; an empty cluster keeps its previous centre.
    """
    num_envs = points.shape[0]
    centroid = points.mean(1, keepdim=True)  # (E,1,2)
    if k == 1:
        return centroid
    first = ((points - centroid) ** 2).sum(-1).argmin(1)  # (E,)
    idx = torch.arange(num_envs, device=points.device)
    centres = [points[idx, first]]  # list of (E,2): k is the UAV count, a handful
    dist = ((points - centres[0][:, None]) ** 2).sum(-1)  # (E,K)
    for _ in range(1, k):
        nxt = dist.argmax(1)
        centres.append(points[idx, nxt])
        dist = torch.minimum(dist, ((points - centres[-1][:, None]) ** 2).sum(-1))
    c = torch.stack(centres, 1)  # (E,k,2)
    for _ in range(iterations):
        d = ((points[:, :, None] - c[:, None]) ** 2).sum(-1)  # (E,K,k)
        assign = torch.nn.functional.one_hot(d.argmin(-1), k).to(points.dtype)  # (E,K,k)
        count = assign.sum(1)  # (E,k)
        total = torch.einsum("ekc,ekd->ecd", assign, points)
        c = torch.where(count[..., None] > 0, total / count.clamp(min=1)[..., None], c)
    return c
