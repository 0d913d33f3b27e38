"""The fast paths of the world step and the allocators give the plain paths' bits: complex-viewed
point selections (``aeronet.core.xy_ops``), the scalar bounds of a square area (``_Box``),
numpy's row sort (``sorted_rows``) and the served mask (``served_mask``)."""

from __future__ import annotations

import pytest
import torch

from aeronet.core.motion import _Box
from aeronet.core.xy_ops import gather_xy, where_xy


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_where_xy_equals_broadcast_where(dtype: torch.dtype) -> None:
    gen = torch.Generator().manual_seed(0)
    base = torch.randn(8, 7, 2, generator=gen, dtype=dtype)
    other = torch.randn(8, 9, 2, generator=gen, dtype=dtype)[:, 2:]  # a slice: still viewable
    mask = torch.rand(8, 7, generator=gen) > 0.5
    want = torch.where(mask[..., None], base, other)
    got = where_xy(mask, base, other)
    assert got.dtype == dtype and torch.equal(got, want)
    # Layouts without a complex view take the plain path.
    odd = torch.randn(8, 7, 3, generator=gen, dtype=dtype)[..., 1:]  # stride (21, 3, 1)
    assert torch.equal(where_xy(mask, odd, base), torch.where(mask[..., None], odd, base))
    ints = torch.arange(8 * 7 * 2).view(8, 7, 2)
    assert torch.equal(where_xy(mask, ints, ints * 2), torch.where(mask[..., None], ints, ints * 2))


def test_gather_xy_equals_gather() -> None:
    gen = torch.Generator().manual_seed(1)
    xy = torch.randn(5, 4, 2, generator=gen)
    index = torch.randint(0, 4, (5, 11), generator=gen)
    want = torch.gather(xy, 1, index.unsqueeze(-1).expand(-1, -1, 2))
    assert torch.equal(gather_xy(xy, index), want)
    sliced = torch.randn(5, 7, 2, generator=gen)[:, 3:]
    want = torch.gather(sliced, 1, index.unsqueeze(-1).expand(-1, -1, 2))
    assert torch.equal(gather_xy(sliced, index), want)


@pytest.mark.parametrize("side", [300.0, 0.1, 123.456789])
def test_square_box_takes_the_tensor_path_bits(side: float) -> None:
    """Scalar bounds round like the (2,) tensor: unfold and fold agree bit for bit, walls
    and their neighbours included."""
    box = _Box((side, side), torch.float32, torch.device("cpu"))
    assert box.side == side
    t = torch.tensor((side, side))
    gen = torch.Generator().manual_seed(2)
    x = (torch.rand(4096, 2, generator=gen) * 5 - 2) * side
    edges = torch.tensor([0.0, side, -side, 2 * side, 3 * side, -2 * side]).repeat(2, 1).T
    x = torch.cat((x, edges, torch.nextafter(edges, edges + 1), torch.nextafter(edges, edges - 1)))
    want_u = torch.clamp(x, -t, 2 * t)
    got_u = box.unfold(x.clone())
    assert torch.equal(got_u, want_u)
    folded = want_u.abs()
    assert torch.equal(box.fold(got_u), torch.where(folded > t, 2 * t - folded, folded))
    assert torch.equal(box.outside(got_u), (want_u < 0) | (want_u > t))


def test_rectangular_box_uses_both_sides() -> None:
    box = _Box((300.0, 200.0), torch.float32, torch.device("cpu"))
    assert box.side is None
    u = box.unfold(torch.tensor([[350.0, 350.0], [-10.0, 450.0]]))
    assert torch.equal(u, torch.tensor([[350.0, 350.0], [-10.0, 400.0]]))
    assert torch.equal(box.fold(u), torch.tensor([[250.0, 50.0], [10.0, 0.0]]))


@pytest.mark.parametrize("descending", [False, True])
def test_sorted_rows_are_torch_sort_values(descending: bool) -> None:
    """numpy's sort on the CPU gives ``torch.sort``'s values, ties and sentinels included,
    also inside inference mode (the rollout's)."""
    from aeronet.allocation.common import sorted_rows

    gen = torch.Generator().manual_seed(3)
    x = torch.rand(300, 22, generator=gen, dtype=torch.float64)
    x[:, 5] = x[:, 3]  # ties
    x[::7, 2:9] = 1e300  # the masked users' sentinel
    x[::11, :4] = 0.0
    want = x.sort(1, descending=descending).values
    assert torch.equal(sorted_rows(x, descending), want)
    with torch.inference_mode():
        y = x.clone()
        assert torch.equal(sorted_rows(y, descending), want)
    xt = x.T.contiguous().T  # a strided view
    assert torch.equal(sorted_rows(xt, descending), want)


def test_served_mask_is_one_hot_and_rejects_bad_indices() -> None:
    from aeronet.core.simulator import served_mask

    gen = torch.Generator().manual_seed(4)
    for u in (1, 3):
        serving = torch.randint(0, u, (50, 7), generator=gen)
        want = torch.nn.functional.one_hot(serving, u).permute(0, 2, 1).bool()
        assert torch.equal(served_mask(serving, u), want)
    for bad in ([[0, 3]], [[-1, 0]]):
        with pytest.raises(ValueError, match="outside"):
            served_mask(torch.tensor(bad), 2)
    assert served_mask(torch.zeros(0, 4, dtype=torch.int64), 2).shape == (0, 2, 4)
