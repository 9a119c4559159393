"""fla's GSA ops behind our contract (l2world.models.ops.gsa.fla) and the backend dispatch; the
Triton kernel itself on CUDA: tests/gpu/test_gsa_cuda.py."""

import pytest
import torch

from l2world.models.ops.gsa import (GSABackendError, gsa_chunk, gsa_chunkwise, gsa_fla,
                                    gsa_naive, resolve_backend)
from l2world.models.ops.gsa.fla import fla_naive_kernel
from test_gsa_ops import make_inputs, outputs_and_grads

NAMES = ["o", "hk", "hv", "dq", "dk", "dv", "ds", "dg", "dhk0", "dhv0"]


def assert_rel_close(got, want, tol):
    """||got - want|| / ||want|| < tol for every output and gradient (fp32 kernels against an
    fp64 reference, where an elementwise tolerance would be dominated by near-zero entries)."""
    for name, a, b in zip(NAMES, got, want):
        a, b = a.detach().double().cpu(), b.detach().double().cpu()
        err = (a - b).norm() / b.norm().clamp_min(1e-30)
        assert a.shape == b.shape and err < tol, f"{name}: relative error {err:.2e} >= {tol}"


@pytest.mark.skipif(fla_naive_kernel() is None, reason="fla not installed (pip install '.[fla]')")
@pytest.mark.parametrize("T", [1, 63, 130])
def test_fla_naive_through_our_wrapper_matches_our_naive(T):
    """Runs on a CPU: fla's pure-torch reference through gsa_fla's conversion (layout, scale,
    carried state, state layout, dtypes) must give our naive op's outputs, final state and
    gradients. fla's reference computes in fp32, so the match is to fp32 precision."""
    inputs = make_inputs(2, T, 3, 4, 5, 6)
    want = outputs_and_grads(gsa_naive, *inputs)
    got = outputs_and_grads(gsa_fla, *inputs, kernel=fla_naive_kernel())
    assert got[0].dtype == torch.float64 and got[1].dtype == torch.float64  # our contract
    assert_rel_close(got, want, tol=1e-5)


@pytest.mark.skipif(fla_naive_kernel() is None, reason="fla not installed (pip install '.[fla]')")
def test_fla_wrapper_uses_scale_and_state():
    """A wrapper that dropped the scale or the carried state would still run: check both
    change fla's result exactly as they change ours."""
    q, k, v, s, g, h0 = make_inputs(1, 17, 2, 4, 4, 3)
    kernel = fla_naive_kernel()
    for kw in ({"scale": 0.3}, {"initial_state": h0}):
        ours, _ = gsa_naive(q, k, v, s, g, **kw)
        theirs, _ = gsa_fla(q, k, v, s, g, kernel=kernel, **kw)
        torch.testing.assert_close(theirs, ours, atol=1e-5, rtol=1e-5)
        assert not torch.allclose(theirs, gsa_naive(q, k, v, s, g)[0], atol=1e-3)


def test_wrapper_asks_old_fla_for_time_second_layout():
    """fla versions whose ops take head_first default to [B, H, T, ...]; ours is [B, T, H, ...]."""
    seen = {}

    def old_kernel(q, k, v, s, g, scale=None, initial_state=None, output_final_state=False,
                   head_first=True):
        seen["head_first"] = head_first
        return gsa_naive(q, k, v, s, g, scale, initial_state, output_final_state)

    inputs = make_inputs(1, 5, 2, 3, 3, 4, with_state=False)[:5]
    o, _ = gsa_fla(*inputs, kernel=old_kernel)
    assert seen == {"head_first": False}
    torch.testing.assert_close(o, gsa_naive(*inputs)[0])


def test_backend_dispatch_on_cpu():
    assert resolve_backend("auto", "cpu") == "ours"
    assert resolve_backend("ours", "cpu") == "ours"
    with pytest.raises(GSABackendError, match="needs a CUDA device"):
        resolve_backend("fla", "cpu")
    with pytest.raises(GSABackendError, match="'triton'.*valid: auto, ours, fla"):
        resolve_backend("triton", "cpu")
    inputs = make_inputs(1, 19, 2, 3, 3, 4)
    o, state = gsa_chunkwise(*inputs[:5], initial_state=inputs[5], output_final_state=True,
                             chunk_size=8)
    o2, state2 = gsa_chunk(*inputs[:5], initial_state=inputs[5], output_final_state=True,
                           chunk_size=8)
    assert torch.equal(o, o2) and all(torch.equal(a, b) for a, b in zip(state, state2))

