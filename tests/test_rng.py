"""The counter-based RNG: batch independence, determinism, sane statistics."""

from __future__ import annotations

import pytest
import torch

from aeronet.core.rng import BatchedRNG, stream_id


def make(seeds: list[int]) -> BatchedRNG:
    r = BatchedRNG(len(seeds))
    r.reseed(torch.tensor(seeds))
    return r


def test_env_draws_do_not_depend_on_the_batch():
    small, big = make([5, 9]), make([1, 5, 2, 9, 3])
    for _ in range(3):
        a = small.uniform("x", (7,))
        b = big.uniform("x", (7,))
        assert torch.equal(a[0], b[1]) and torch.equal(a[1], b[3])
        small.advance()
        big.advance()


def test_same_seed_same_bits_and_streams_differ():
    a, b = make([3]), make([3])
    assert torch.equal(a.bits("s", (100,)), b.bits("s", (100,)))
    assert not torch.equal(a.bits("s", (100,)), a.bits("t", (100,)))
    assert not torch.equal(a.bits("s", (100,), index=0), a.bits("s", (100,), index=1))
    before = a.bits("s", (10,))
    a.advance()
    assert not torch.equal(before, a.bits("s", (10,)))


def test_masked_reseed_touches_only_masked_envs():
    r = make([1, 2, 3])
    r.advance()
    key, counter = r.key.clone(), r.counter.clone()
    r.reseed(torch.tensor([7, 8, 9]), torch.tensor([False, True, False]))
    assert r.key[0] == key[0] and r.key[2] == key[2] and r.key[1] != key[1]
    assert r.counter.tolist() == [counter[0].item(), 0, counter[2].item()]


def test_uniform_and_normal_moments():
    r = make([11])
    u = r.uniform("u", (200_000,), torch.float64)
    assert u.min() > 0 and u.max() < 1
    assert abs(u.mean().item() - 0.5) < 0.005 and abs(u.var().item() - 1 / 12) < 0.002
    n = r.normal("n", (200_000,), torch.float64)
    assert abs(n.mean().item()) < 0.01 and abs(n.std().item() - 1) < 0.01
    # float32 uniforms: strictly inside (0, 1) (a log or 1/u downstream never sees 0 or 1) and
    # with the same moments as the float64 ones.
    u32 = r.uniform("u32", (200_000,), torch.float32)
    assert u32.dtype == torch.float32
    assert float(u32.min()) > 0.0 and float(u32.max()) < 1.0
    assert abs(u32.double().mean().item() - 0.5) < 0.005
    assert abs(u32.double().var().item() - 1 / 12) < 0.002


def test_stream_ids_are_stable():
    assert stream_id("mobility.rp_step") == stream_id("mobility.rp_step")
    assert stream_id("a") != stream_id("b")


def test_fork_is_salted_repeated_and_leaves_the_parent_alone() -> None:
    from aeronet.core.rng import salted

    rng = BatchedRNG(3)
    rng.reseed(torch.tensor([5, 6, 7]))
    rng.advance()
    key, counter = rng.key.clone(), rng.counter.clone()
    child = rng.fork(0x6EED, repeats=4)
    assert child.num_envs == 12
    assert torch.equal(child.key, salted(key, 0x6EED).repeat_interleave(4))
    assert torch.equal(child.counter, counter.repeat_interleave(4))
    assert torch.equal(rng.key, key) and torch.equal(rng.counter, counter)
    # rows of one environment draw alike, and never what the parent draws
    u = child.uniform("los", (5,)).reshape(3, 4, 5)
    assert torch.equal(u[:, 0], u[:, 3])
    assert not torch.equal(u[:, 0], rng.uniform("los", (5,)))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_numpy_path_on_cpu_is_the_torch_path_bit_for_bit(
    dtype: torch.dtype, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On the CPU the hashes run in numpy; other devices run the torch expressions. Both give
    the same bits (raw hashes, uniforms, normals), counters and keys of all sizes included."""
    import aeronet.core.rng as rng_mod

    r = BatchedRNG(37)
    r.reseed(torch.arange(37, dtype=torch.int64) * 7919 - 5)
    r.counter.copy_(torch.arange(37) * 1_000_003)
    draws = []
    for numpy_path in (True, False):
        monkeypatch.setattr(rng_mod, "NUMPY_ON_CPU", numpy_path)
        draws.append(
            [
                r.bits("a", (5, 3)),
                r.bits("a", (1,), index=3),
                r.uniform("b", (11,), dtype),
                r.uniform("b", (0,), dtype),
                r.normal("c", (4, 2), dtype),
            ]
        )
    for x, y in zip(*draws, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert torch.equal(x, y)
    with torch.inference_mode():
        assert torch.equal(r.uniform("b", (11,), dtype), draws[0][2])
