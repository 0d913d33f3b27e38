"""Row selections on ``(..., 2)`` point tensors, one complex element per point.

On the CPU, ``torch.where(mask[..., None], a, b)`` and ``torch.gather`` over ``(E, K, 2)``
points run a broadcast inner loop of length 2 and are ~3x slower than the same selection on
``(E, K)`` complex numbers (a view: no copy). Selecting or gathering copies values, so the
bits are the same. Tensors whose layout has no complex view (an odd stride, an integer
dtype) or that live on another device than the CPU or CUDA take the plain path.
"""

from __future__ import annotations

import torch

_COMPLEX = {torch.float32, torch.float64}
#: Devices whose where / gather take complex tensors (others take the plain path).
_DEVICES = {"cpu", "cuda"}


def _as_complex(x: torch.Tensor) -> torch.Tensor | None:
    """The complex view of ``x (..., 2)``, or None when its layout has none."""
    if (
        x.dtype not in _COMPLEX
        or x.device.type not in _DEVICES
        or x.dim() < 2
        or x.shape[-1] != 2
        or x.stride(-1) != 1
        or x.storage_offset() % 2
        or any(s % 2 for s in x.stride()[:-1])
    ):
        return None
    return torch.view_as_complex(x)


def where_xy(mask: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``torch.where(mask[..., None], a, b)`` for points ``a, b (..., 2)`` and ``mask (...)``;
    the result is a new contiguous tensor."""
    ca, cb = _as_complex(a), _as_complex(b)
    if ca is None or cb is None or a.shape != b.shape or a.dtype != b.dtype:
        return torch.where(mask[..., None], a, b)
    return torch.view_as_real(torch.where(mask, ca, cb))


def gather_xy(xy: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Points ``xy (E, G, 2)`` at ``index (E, K)`` int64 along dim 1 -> ``(E, K, 2)``
    (``torch.gather`` of both coordinates)."""
    c = _as_complex(xy)
    if c is None or xy.dim() != 3:
        return torch.gather(xy, 1, index.unsqueeze(-1).expand(-1, -1, 2))
    return torch.view_as_real(torch.gather(c, 1, index))
