"""Gated Slot Attention ops: chunk and recurrent paths against the naive reference."""

import math

import pytest
import torch

from l2world.models.ops import gsa_chunk, gsa_naive, gsa_recurrent, gsa_step

F64 = torch.float64


def make_inputs(B, T, H, K, V, M, dtype=F64, gate_min=-3.0, seed=0, with_state=True):
    """q, k, v, s, g and an initial state; g in [gate_min, 0], s in [0, 1] (independent leaves
    so that their gradients are tested separately)."""
    gen = torch.Generator().manual_seed(seed)
    rand = lambda *shape: torch.randn(*shape, generator=gen, dtype=dtype)  # noqa: E731
    q, k, v = rand(B, T, H, K), rand(B, T, H, K), rand(B, T, H, V)
    s = torch.rand(B, T, H, M, generator=gen, dtype=dtype)
    g = gate_min * torch.rand(B, T, H, M, generator=gen, dtype=dtype)
    h0 = (rand(B, H, K, M), rand(B, H, M, V)) if with_state else None
    return q, k, v, s, g, h0


def outputs_and_grads(fn, q, k, v, s, g, h0, **kw):
    """Run fn, reduce o and the final state to a scalar with fixed random weights, and return
    [o, hk, hv, dq, dk, dv, ds, dg, dhk0, dhv0]."""
    leaves = [x.detach().requires_grad_() for x in (q, k, v, s, g, *h0)]
    o, (hk, hv) = fn(*leaves[:5], initial_state=tuple(leaves[5:]), output_final_state=True, **kw)
    gen = torch.Generator().manual_seed(1)  # the same weights for every dtype and device
    loss = sum((x * torch.randn(x.shape, generator=gen, dtype=F64).to(x)).sum()
               for x in (o, hk, hv))
    return [o, hk, hv, *torch.autograd.grad(loss, leaves)]


def assert_all_close(got, want, atol=1e-10, rtol=1e-8):
    names = ["o", "hk", "hv", "dq", "dk", "dv", "ds", "dg", "dhk0", "dhv0"]
    for name, a, b in zip(names, got, want):
        torch.testing.assert_close(a, b, atol=atol, rtol=rtol, msg=lambda m: f"{name}: {m}")


@pytest.mark.parametrize(
    "T, chunk_size, shape",
    [
        (1, 16, (2, 2, 4, 5, 6)),
        (63, 16, (2, 2, 4, 5, 6)),
        (63, 5, (2, 2, 4, 5, 6)),
        (200, 16, (2, 2, 4, 5, 6)),
        (200, 64, (1, 2, 3, 4, 7)),
        (1000, 16, (1, 1, 3, 4, 5)),
    ],
)
def test_chunk_matches_naive_outputs_grads_and_state(T, chunk_size, shape):
    B, H, K, V, M = shape
    inputs = make_inputs(B, T, H, K, V, M)
    want = outputs_and_grads(gsa_naive, *inputs)
    got = outputs_and_grads(gsa_chunk, *inputs, chunk_size=chunk_size)
    assert_all_close(got, want)


@pytest.mark.parametrize("T", [1, 63, 200])
def test_recurrent_matches_naive_outputs_grads_and_state(T):
    inputs = make_inputs(2, T, 2, 4, 5, 6)
    want = outputs_and_grads(gsa_naive, *inputs)
    assert_all_close(outputs_and_grads(gsa_recurrent, *inputs), want)


def test_chunk_gradcheck_tiny():
    q, k, v, s, g, h0 = make_inputs(1, 7, 1, 2, 3, 2)
    leaves = [x.requires_grad_() for x in (q, k, v, s, g, *h0)]

    def fn(q, k, v, s, g, hk, hv):
        o, (hk, hv) = gsa_chunk(q, k, v, s, g, initial_state=(hk, hv), output_final_state=True,
                                chunk_size=3)
        return o, hk, hv

    assert torch.autograd.gradcheck(fn, leaves)


def test_without_initial_state_equals_zero_state():
    q, k, v, s, g, (hk, hv) = make_inputs(2, 19, 2, 3, 4, 5)
    zero = (torch.zeros_like(hk), torch.zeros_like(hv))
    for fn in (gsa_naive, gsa_chunk, gsa_recurrent):
        o0, f0 = fn(q, k, v, s, g, output_final_state=True)
        o1, f1 = fn(q, k, v, s, g, initial_state=zero, output_final_state=True)
        torch.testing.assert_close(o0, o1)
        torch.testing.assert_close(f0, f1)
        assert fn(q, k, v, s, g)[1] is None


@pytest.mark.parametrize("T1", [1, 16, 37])
def test_carried_state_equals_one_run(T1):
    q, k, v, s, g, h0 = make_inputs(2, 80, 2, 4, 5, 6)
    full, full_state = gsa_chunk(q, k, v, s, g, initial_state=h0, output_final_state=True)
    first = [x[:, :T1] for x in (q, k, v, s, g)]
    second = [x[:, T1:] for x in (q, k, v, s, g)]
    o1, mid = gsa_chunk(*first, initial_state=h0, output_final_state=True)
    o2, end = gsa_chunk(*second, initial_state=mid, output_final_state=True)
    torch.testing.assert_close(torch.cat([o1, o2], 1), full)
    torch.testing.assert_close(end, full_state)

    state, steps = mid, []
    for t in range(80 - T1):
        o_t, state = gsa_step(*(x[:, t] for x in second), state)
        steps.append(o_t)
    torch.testing.assert_close(torch.stack(steps, 1), full[:, T1:])
    torch.testing.assert_close(state, full_state)


def test_extreme_gates_match_naive():
    """Gates down to -200 per step: a factorised exp(b_t) * exp(-b_j) would overflow here."""
    q, k, v, s, g, h0 = make_inputs(1, 50, 2, 3, 4, 5)
    gen = torch.Generator().manual_seed(2)
    strong = torch.rand(g.shape, generator=gen) < 0.5
    g = torch.where(strong, -200.0 * torch.rand(g.shape, generator=gen, dtype=F64), 1e-9 * g)
    assert (g <= 0).all() and g.min() < -100 and g.max() > -1e-8
    assert_all_close(outputs_and_grads(gsa_chunk, q, k, v, s, g, h0, chunk_size=16),
                     outputs_and_grads(gsa_naive, q, k, v, s, g, h0))


@pytest.mark.slow
def test_finite_over_100k_steps():
    """fp32, half the slots forgetting almost everything each step (g = -80) and half almost
    nothing (g = -1e-7): forward and backward of the chunk form stay finite over 1e5 tokens."""
    T = 100_000
    q, k, v, s, g, _ = make_inputs(1, T, 1, 8, 8, 8, dtype=torch.float32, with_state=False)
    strong = torch.rand(g.shape, generator=torch.Generator().manual_seed(3)) < 0.5
    g = torch.where(strong, torch.full_like(g, -80.0), torch.full_like(g, -1e-7))
    s = torch.where(strong, torch.ones_like(s), torch.full_like(s, 1e-7))
    leaves = [x.requires_grad_() for x in (q, k, v, s, g)]
    o, (hk, hv) = gsa_chunk(*leaves, output_final_state=True)
    (o.sum() + hk.sum() + hv.sum()).backward()
    assert torch.isfinite(o).all() and torch.isfinite(hk).all() and torch.isfinite(hv).all()
    assert all(torch.isfinite(x.grad).all() for x in leaves)

    state = None
    with torch.no_grad():
        for t in range(0, T, 10):  # 1e4 steps over every 10th token: the loop is slow in Python
            o_t, state = gsa_step(q[:, t], k[:, t], v[:, t], s[:, t], g[:, t], state)
    assert torch.isfinite(o_t).all() and all(torch.isfinite(x).all() for x in state)


def test_low_precision_inputs_accumulate_in_fp32():
    q, k, v, s, g, _ = make_inputs(1, 40, 2, 4, 4, 4, dtype=torch.float32, with_state=False)
    want = gsa_naive(q, k, v, s, g)[0]
    low = [x.bfloat16() for x in (q, k, v, s, g)]
    o, (hk, hv) = gsa_chunk(*low, output_final_state=True)
    assert o.dtype == torch.bfloat16 and hk.dtype == hv.dtype == torch.float32
    torch.testing.assert_close(o.float(), want, atol=0.1, rtol=0.1)


def test_default_scale_is_inverse_sqrt_k():
    q, k, v, s, g, h0 = make_inputs(1, 9, 1, 4, 3, 2)
    a = gsa_chunk(q, k, v, s, g, initial_state=h0)[0]
    b = gsa_chunk(q, k, v, s, g, scale=1 / math.sqrt(4), initial_state=h0)[0]
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, gsa_chunk(q, k, v, s, g, scale=1.0, initial_state=h0)[0])


@pytest.mark.parametrize("fn", [gsa_naive, gsa_chunk, gsa_recurrent])
def test_bad_shapes_are_rejected(fn):
    q, k, v, s, g, (hk, hv) = make_inputs(1, 5, 2, 3, 4, 5)
    with pytest.raises(ValueError, match="q and k"):
        fn(q, k[..., :2], v, s, g)
    with pytest.raises(ValueError, match="s and g"):
        fn(q, k, v, s, g[..., :2])
    with pytest.raises(ValueError, match="initial_state"):
        fn(q, k, v, s, g, initial_state=(hk, hv[..., :1]))


@pytest.mark.parametrize("fn", [gsa_chunk, gsa_recurrent])
def test_outputs_do_not_depend_on_future_tokens(fn):
    q, k, v, s, g, h0 = make_inputs(2, 40, 2, 3, 4, 5)
    t0 = 21  # inside a chunk of 16, so the intra-chunk mask is what is tested
    later = [x.clone() for x in (q, k, v, s, g)]
    for x in later:
        x[:, t0:] = x[:, t0:].flip(1)
    a = fn(q, k, v, s, g, initial_state=h0)[0]
    b = fn(*later, initial_state=h0)[0]
    assert torch.equal(a[:, :t0], b[:, :t0])
    assert not torch.allclose(a[:, t0:], b[:, t0:])


@pytest.mark.parametrize("where", [(0, 0, 0, 0), (1, 36, 1, 4)])
def test_chunk_refuses_positive_gates(where):
    """The chunk form clamps exp(b_t - b_j) to <= 1, exact only for g <= 0: one gate above 0,
    at the first or at an inner token, is refused instead of giving a wrong output."""
    q, k, v, s, g, h0 = make_inputs(2, 37, 2, 3, 4, 5)
    g[where] = 0.25
    with pytest.raises(ValueError, match=r"g <= 0.*max g = 0\.25"):
        gsa_chunk(q, k, v, s, g, initial_state=h0)
    # the literal recurrences stay right for g > 0 and agree with each other
    torch.testing.assert_close(gsa_recurrent(q, k, v, s, g, initial_state=h0)[0],
                               gsa_naive(q, k, v, s, g, initial_state=h0)[0])
    g[where] = 0.0  # the boundary of the contract is accepted
    torch.testing.assert_close(gsa_chunk(q, k, v, s, g, initial_state=h0)[0],
                               gsa_naive(q, k, v, s, g, initial_state=h0)[0])


def test_layer_bad_values_are_model_errors():
    """The layer's bad values are user input (ModelError: L2WorldError and ValueError), the op's
    tensor contracts above are a caller's bug (plain ValueError: the CLI shows a traceback)."""
    from l2world.errors import L2WorldError
    from l2world.models.base import ModelError
    from l2world.models.gsa import GatedSlotAttention

    with pytest.raises(ModelError, match="d_model=10 must be divisible by n_heads=4"):
        GatedSlotAttention(d_model=10, n_heads=4, n_slots=2)
    layer = GatedSlotAttention(d_model=8, n_heads=2, n_slots=2)
    with pytest.raises(ModelError, match="'fast'") as err:
        layer(torch.zeros(1, 3, 8), mode="fast")
    assert isinstance(err.value, ValueError) and isinstance(err.value, L2WorldError)
    q, k, v, s, g, _ = make_inputs(1, 5, 2, 3, 4, 5)
    with pytest.raises(ValueError) as err:
        gsa_chunk(q, k, v, s, g.abs() + 1)
    assert not isinstance(err.value, L2WorldError)
