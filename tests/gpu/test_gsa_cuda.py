"""GSA on CUDA: fla's Triton ``chunk_gsa`` (through ``gsa_fla``) and our chunk form against our
naive reference, with the CPU parity tests' tolerances (tests/models/test_gsa_ops.py,
test_gsa_fla.py): outputs, final states and gradients, odd T, a carried state."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))
from test_gsa_fla import assert_rel_close  # noqa: E402
from test_gsa_ops import assert_all_close, make_inputs, outputs_and_grads  # noqa: E402

from l2world.models.ops.gsa import gsa_chunk, gsa_fla, gsa_naive, resolve_backend  # noqa: E402
from l2world.models.ops.gsa.fla import fla_chunk_kernel  # noqa: E402

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device (torch.cuda.is_available() False)")]
needs_fla = pytest.mark.skipif(torch.cuda.is_available() and fla_chunk_kernel() is None,
                               reason="needs fla with triton (pip install '.[fla]')")


def _cuda(inputs, dtype=None):
    """make_inputs' (q, k, v, s, g, (hk, hv)) on the GPU, optionally cast."""
    move = lambda x: x.cuda() if dtype is None else x.cuda().to(dtype)  # noqa: E731
    return (*(move(x) for x in inputs[:5]), tuple(move(x) for x in inputs[5]))


@pytest.mark.parametrize("T, chunk_size", [(63, 16), (500, 16), (200, 64)])
def test_our_chunk_on_cuda_matches_naive_in_fp64(T, chunk_size):
    """Our chunk form on the GPU, fp64, to the CPU test's 1e-10 / 1e-8."""
    inputs = _cuda(make_inputs(2, T, 2, 4, 5, 6))
    assert_all_close(outputs_and_grads(gsa_chunk, *inputs, chunk_size=chunk_size),
                     outputs_and_grads(gsa_naive, *inputs))


@needs_fla
@pytest.mark.parametrize("T", [1, 63, 500])
def test_fla_chunk_on_cuda_matches_our_naive(T):
    """fla's Triton kernel through our contract against our naive reference (fp64 on the same
    device): outputs, final state and gradients, odd T, carried state. fp32 inputs; Triton's
    dots may use TF32, hence the relative tolerance."""
    assert resolve_backend("auto", "cuda") == "fla"
    inputs = make_inputs(2, T, 4, 32, 32, 64)
    want = outputs_and_grads(gsa_naive, *_cuda(inputs))
    got = outputs_and_grads(gsa_fla, *_cuda(inputs, torch.float32))
    assert got[0].dtype == torch.float32 and got[1].dtype == torch.float32  # our contract
    assert_rel_close(got, want, tol=5e-3)


@needs_fla
@pytest.mark.parametrize("T", [63, 500])
def test_fla_chunk_matches_our_chunk_in_fp32(T):
    """The two fast paths side by side at the layer's working precision (fp32 on CUDA)."""
    inputs = _cuda(make_inputs(2, T, 4, 32, 32, 64), torch.float32)
    assert_rel_close(outputs_and_grads(gsa_fla, *inputs),
                     outputs_and_grads(gsa_chunk, *inputs, chunk_size=16), tol=5e-3)


@needs_fla
def test_fla_chunk_carries_state_across_segments():
    """Two segments with the state carried equal one pass over both (the trainer's block
    recurrence relies on it)."""
    q, k, v, s, g, h0 = _cuda(make_inputs(1, 130, 4, 32, 32, 64), torch.float32)
    whole, hw = gsa_fla(q, k, v, s, g, initial_state=h0, output_final_state=True)
    a, ha = gsa_fla(*(x[:, :67] for x in (q, k, v, s, g)), initial_state=h0,
                    output_final_state=True)
    b, hb = gsa_fla(*(x[:, 67:] for x in (q, k, v, s, g)), initial_state=ha,
                    output_final_state=True)
    assert_rel_close([torch.cat([a, b], 1), *hb], [whole, *hw], tol=5e-3)  # o, hk, hv (TF32 tiles)
