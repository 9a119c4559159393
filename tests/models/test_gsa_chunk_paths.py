"""The two paths of the chunk form (ops/gsa/chunk.py): the factorised matmul path and the exact
pair-weight path each match the naive reference, and "auto" picks the exact one exactly where
a chunk's decay is past the factorisation's range."""

import pytest
import torch

from l2world.models.ops import gsa_chunk, gsa_naive
from l2world.models.ops.gsa.chunk import gsa_chunk_path, pick_path, span_limit
from l2world.models.ops.gsa.scan import chunk_inputs
from test_gsa_ops import assert_all_close, make_inputs, outputs_and_grads
from test_gsa_fla import assert_rel_close


@pytest.mark.parametrize("path", ["factorised", "exact"])
@pytest.mark.parametrize("T, chunk_size", [(1, 16), (63, 16), (200, 64), (77, 32)])
def test_each_path_matches_naive(path, T, chunk_size):
    inputs = make_inputs(2, T, 2, 4, 5, 6)
    want = outputs_and_grads(gsa_naive, *inputs)
    got = outputs_and_grads(gsa_chunk_path, *inputs, chunk_size=chunk_size, path=path)
    assert_all_close(got, want)


def _gates_with_span(span: float, T=64, C=16):
    """q..g, h0 whose every chunk of C decays by exactly `span` in every slot (fp32)."""
    q, k, v, s, g, h0 = make_inputs(1, T, 2, 4, 5, 6, dtype=torch.float32)
    return q, k, v, s, torch.full_like(g, -span / C), h0


def test_auto_takes_the_exact_path_only_past_the_span_limit():
    limit = span_limit(torch.float32)
    assert 88 < limit < 89 and 709 < span_limit(torch.float64) < 710
    for span, want in ((limit - 1, "factorised"), (limit + 1, "exact")):
        q, k, v, s, g, h0 = _gates_with_span(span)
        x = chunk_inputs(q, k, v, s, g, None, h0, 16)
        assert pick_path(x) == want, span


@pytest.mark.parametrize("span", [1.0, 43.0, 87.0])
def test_factorised_fp32_is_as_accurate_as_exact_up_to_the_limit(span):
    """fp32 against the fp64 naive reference: at the largest span the factorised path takes,
    outputs, states and gradients are as close as the exact path's (relative error < 1e-4)."""
    q, k, v, s, g, h0 = _gates_with_span(span)
    want = _fp64_weighted(gsa_naive, q.double(), k.double(), v.double(), s.double(), g.double(),
                          tuple(x.double() for x in h0))
    for path in ("factorised", "exact"):
        got = _fp64_weighted(gsa_chunk_path, q, k, v, s, g, h0, chunk_size=16, path=path)
        assert_rel_close(got, want, 1e-4)


def _fp64_weighted(fn, q, k, v, s, g, h0, **kw):
    """``outputs_and_grads`` with the loss weights drawn in fp64 whatever the inputs' dtype."""
    leaves = [x.detach().requires_grad_() for x in (q, k, v, s, g, *h0)]
    o, (hk, hv) = fn(*leaves[:5], initial_state=tuple(leaves[5:]), output_final_state=True, **kw)
    gen = torch.Generator().manual_seed(1)
    loss = sum((x * torch.randn(x.shape, generator=gen, dtype=torch.float64).to(x.dtype)).sum()
               for x in (o, hk, hv))
    return [o, hk, hv, *torch.autograd.grad(loss, leaves)]


def test_gsa_chunk_is_the_auto_path():
    inputs = make_inputs(1, 40, 2, 3, 4, 5)
    for gates in (inputs[4], inputs[4] * 100):  # a factorised call and an exact one
        args = (*inputs[:4], gates)
        a = gsa_chunk(*args, initial_state=inputs[5], chunk_size=8)[0]
        b = gsa_chunk_path(*args, initial_state=inputs[5], chunk_size=8, path="auto")[0]
        assert torch.equal(a, b)


def test_unknown_path_is_refused():
    q, k, v, s, g, h0 = make_inputs(1, 5, 1, 2, 2, 2)
    with pytest.raises(ValueError, match="path must be one of"):
        gsa_chunk_path(q, k, v, s, g, path="fast")
