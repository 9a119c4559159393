"""SequenceModel and its GSA layer: training path == reference == recurrent path."""

import dataclasses

import pytest
import torch

from l2world.models.gsa import GatedSlotAttention
from l2world.models.sequence import SequenceConfig, SequenceModel, detach_state

TINY = SequenceConfig(d_model=16, n_layers=2, n_heads=2, n_slots=6, mlp_hidden=24, chunk_size=8)


def tiny_model(seed=0, **overrides):
    torch.manual_seed(seed)
    model = SequenceModel(dataclasses.replace(TINY, **overrides)).double()
    # a random input projection through small weights would give nearly constant gates and
    # slot writes; larger gate weights make every slot's decay matter for the comparison
    for block in model.blocks:
        torch.nn.init.normal_(block.mixer.f_proj.weight, std=1.0)
    return model


def sequence(B=2, T=37, D=16, seed=1):
    return torch.randn(B, T, D, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_chunk_naive_and_step_agree():
    model, x = tiny_model(), sequence()
    y_chunk, s_chunk = model(x)
    y_naive, s_naive = model(x, mode="naive")
    state, ys = None, []
    for t in range(x.shape[1]):
        y_t, state = model.step(x[:, t], state)
        ys.append(y_t)
    torch.testing.assert_close(y_chunk, y_naive)
    torch.testing.assert_close(torch.stack(ys, 1), y_chunk)
    torch.testing.assert_close(s_chunk, s_naive)
    torch.testing.assert_close(state, s_chunk)


@pytest.mark.parametrize("cut", [1, 8, 20])
def test_segments_with_carried_state_equal_whole(cut):
    model, x = tiny_model(), sequence()
    y, final = model(x)
    y1, mid = model(x[:, :cut])
    y2, end = model(x[:, cut:], detach_state(mid))
    torch.testing.assert_close(torch.cat([y1, y2], 1), y)
    torch.testing.assert_close(end, final)


def test_parameter_gradients_chunk_match_naive():
    model, x = tiny_model(), sequence(T=29)
    state = model.init_state(2, dtype=torch.float64)
    state = [(hk + 0.1, hv - 0.1) for hk, hv in state]
    grads = {}
    for mode in ("chunk", "naive"):
        model.zero_grad()
        y, s = model(x, state, mode=mode)
        (y.pow(2).mean() + sum(h.sum() for pair in s for h in pair)).backward()
        grads[mode] = {n: p.grad.clone() for n, p in model.named_parameters()}
    assert grads["chunk"].keys() == grads["naive"].keys()
    for name in grads["chunk"]:
        torch.testing.assert_close(grads["chunk"][name], grads["naive"][name], msg=name)
    assert all(g.abs().sum() > 0 for g in grads["chunk"].values())


def test_detach_state_cuts_the_graph():
    model, x = tiny_model(), sequence(T=10)
    _, state = model(x)
    assert state[0][0].requires_grad
    detached = detach_state(state)
    assert isinstance(detached, list) and isinstance(detached[0], tuple)
    assert not any(h.requires_grad for pair in detached for h in pair)
    assert detach_state(None) is None


def test_state_shapes_and_init_state_is_zero_start():
    model, x = tiny_model(), sequence(T=12)
    zero = model.init_state(2, dtype=torch.float64)
    assert [tuple(h.shape) for h in zero[0]] == [(2, 2, 8, 6), (2, 2, 6, 8)]
    torch.testing.assert_close(model(x, zero)[0], model(x)[0])


def test_config_defaults_and_mlp_width():
    cfg = SequenceConfig()
    defaults = (cfg.d_model, cfg.n_layers, cfg.n_heads, cfg.n_slots, cfg.chunk_size)
    assert defaults == (128, 4, 4, 64, 16)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.d_model = 3
    model = SequenceModel(dataclasses.replace(TINY, mlp_hidden=None))
    assert model.blocks[0].mlp[0].out_features == TINY.d_model
    assert model.blocks[0].mlp[0].bias.abs().sum() == 0


def test_layer_rejects_bad_arguments():
    with pytest.raises(ValueError, match="divisible"):
        GatedSlotAttention(10, 3, 4)
    layer = GatedSlotAttention(8, 2, 4)
    with pytest.raises(ValueError, match="valid modes: chunk, naive"):
        layer(torch.randn(1, 3, 8), mode="fast")


def test_layer_gates_are_in_range():
    layer = GatedSlotAttention(8, 2, 4, gate_logit_normalizer=8.0)
    torch.nn.init.normal_(layer.f_proj.weight, std=10.0)
    (q, k, v, s, g), _ = layer._inputs(torch.randn(3, 5, 8))
    assert (g <= 0).all() and (s >= 0).all() and (s <= 1).all()
    torch.testing.assert_close(s, 1 - g.exp())
    assert q.shape == k.shape == v.shape == (3, 5, 2, 4) and g.shape == (3, 5, 2, 4)


def test_float32_chunk_close_to_naive():
    torch.manual_seed(0)
    model = SequenceModel(dataclasses.replace(TINY, chunk_size=16))
    x = sequence(T=70).float()
    torch.testing.assert_close(model(x)[0], model(x, mode="naive")[0], atol=1e-5, rtol=1e-4)
