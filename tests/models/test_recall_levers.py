"""The recall levers of the sequence model (models.attention, models.sequence): the short
convolution, exact attention layers (hybrid / transformer) and the spread gate init. For each,
the training form equals the recurrent step and carried state, in outputs and gradients."""

import dataclasses
import math

import pytest
import torch

from l2world.models.attention import CausalSelfAttention, ShortConv
from l2world.models.base import ModelError
from l2world.models.gsa import GatedSlotAttention
from l2world.models.sequence import SequenceConfig, SequenceModel, detach_state

BASE = SequenceConfig(d_model=16, n_layers=2, n_heads=2, n_slots=6, mlp_hidden=24, chunk_size=8)
VARIANTS = {"gsa+conv": dict(short_conv=4), "hybrid": dict(mixers="ga"),
            "hybrid+conv": dict(mixers="ag", short_conv=3), "transformer": dict(mixers="aa"),
            "transformer-nope+conv": dict(mixers="aa", rope=False, short_conv=4),
            "gsa+half-lives": dict(gate_half_lives=(10.0, 1000.0))}


def model_of(seed=0, **overrides):
    torch.manual_seed(seed)
    model = SequenceModel(dataclasses.replace(BASE, **overrides)).double()
    for block in model.blocks:  # larger weights than the init so every path matters
        for p in block.mixer.parameters():
            torch.nn.init.normal_(p, std=0.5)
    return model


def sequence(B=2, T=37, D=16, seed=1):
    return torch.randn(B, T, D, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def flat(state):
    return [t for layer in state for t in layer if t is not None]


@pytest.mark.parametrize("variant", VARIANTS)
def test_chunk_naive_and_step_agree(variant):
    model, x = model_of(**VARIANTS[variant]), sequence()
    y, final = model(x)
    y_naive, _ = model(x, mode="naive")
    state, ys = None, []
    for t in range(x.shape[1]):
        y_t, state = model.step(x[:, t], state)
        ys.append(y_t)
    torch.testing.assert_close(y_naive, y)
    torch.testing.assert_close(torch.stack(ys, 1), y)
    for a, b in zip(flat(state), flat(final)):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("cut", [1, 3, 20])
def test_segments_with_carried_state_equal_whole(variant, cut):
    model, x = model_of(**VARIANTS[variant]), sequence()
    y, final = model(x)
    y1, mid = model(x[:, :cut])
    y2, end = model(x[:, cut:], detach_state(mid))
    torch.testing.assert_close(torch.cat([y1, y2], 1), y)
    for a, b in zip(flat(end), flat(final)):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("variant", ["gsa+conv", "hybrid+conv"])
def test_gradients_chunk_match_naive_with_carried_state(variant):
    model, x = model_of(**VARIANTS[variant]), sequence(T=29)
    _, warm = model(sequence(T=5, seed=3))
    grads = {}
    for mode in ("chunk", "naive"):
        model.zero_grad()
        y, s = model(x, detach_state(warm), mode=mode)
        (y.pow(2).mean() + sum(t.sum() for t in flat(s))).backward()
        grads[mode] = [p.grad.clone() for p in model.parameters()]
    for a, b in zip(grads["chunk"], grads["naive"]):
        torch.testing.assert_close(a, b)


def test_short_conv_is_causal_and_sees_the_previous_step():
    torch.manual_seed(0)
    conv = ShortConv(3, 4).double()
    x = sequence(B=1, T=10, D=3)
    y, _ = conv(x, None)
    x2 = x.clone()
    x2[:, 6] += 1.0  # a change at t = 6 moves y at t = 6..9 only
    y2, _ = conv(x2, None)
    moved = (y2 - y).abs().sum(-1)[0] > 0
    assert moved.tolist() == [False] * 6 + [True] * 4
    # a kernel that picks x_{t-1} turns the conv into a token shift
    with torch.no_grad():
        conv.conv.weight.zero_()
        conv.conv.weight[:, 0, -2] = 1.0
    y, _ = conv(x, None)
    torch.testing.assert_close(y[:, 1:], torch.nn.functional.silu(x[:, :-1]))


def test_attention_attends_over_the_whole_carried_cache():
    """A query equal to an early key reads that key's value back through a 3-segment cache."""
    att = CausalSelfAttention(8, 1, use_rope=False).double()
    with torch.no_grad():
        att.qkv.weight.zero_()
        att.qkv.weight[:8, :] = 30 * torch.eye(8)  # q = 30 x
        att.qkv.weight[8:16, :] = torch.eye(8)  # k = x
        att.qkv.weight[16:, :] = torch.eye(8)  # v = x
        att.o_proj.weight.copy_(torch.eye(8))
    x = torch.zeros(1, 30, 8, dtype=torch.float64)
    x[0, :, 0] = 0.05  # a weak common component
    x[0, 3, 5] = 1.0  # the one distinctive step, early
    x[0, 29, 5] = 1.0  # queried again at the end
    state = None
    for seg in (x[:, :10], x[:, 10:20], x[:, 20:]):
        y, state = att(seg, state)
    assert state[0].shape[2] == 30
    assert y[0, -1, 5] > 0.9  # most of the attention on steps 3 and 29


def test_half_life_init_spans_the_range():
    layer = GatedSlotAttention(16, 2, 8, gate_logit_normalizer=8.0)
    layer.init_half_lives(10, 1000)
    f = layer.gate_bias.view(2, 8)
    alpha = torch.exp(torch.nn.functional.logsigmoid(f) / 8.0)
    half_life = math.log(0.5) / torch.log(alpha)
    torch.testing.assert_close(half_life[0], torch.logspace(1, 3, 8), rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(half_life[0], half_life[1])
    with pytest.raises(ModelError, match="half-lives"):
        layer.init_half_lives(0.5, 10)


@pytest.mark.parametrize("bad, match", [(dict(mixers="gx"), "mixers"),
                                        (dict(mixers="g"), "mixers"),
                                        (dict(short_conv=1), "short_conv")])
def test_bad_levers_are_refused(bad, match):
    with pytest.raises(ModelError, match=match):
        dataclasses.replace(BASE, **bad)


def test_world_model_configs_carry_the_levers():
    from l2world.models.transformer import TransformerConfig
    from l2world.models.world_model import WorldModelConfig
    seq = WorldModelConfig(n_layers=2, mixers="ga", short_conv=4, gate_half_life_min=10,
                           gate_half_life_max=1000).sequence_config()
    assert (seq.pattern, seq.short_conv, seq.gate_half_lives) == ("ga", 4, (10, 1000))
    assert TransformerConfig(n_layers=3).sequence_config().pattern == "aaa"
    with pytest.raises(ModelError, match="together"):
        WorldModelConfig(gate_half_life_min=10)


def test_lookup_init_finds_the_step_after_an_earlier_visit():
    """With lookup_init the attention reads, for a repeated (token), the step that followed
    its earlier occurrence: the key of step j carries step j-1."""
    torch.manual_seed(0)
    att = CausalSelfAttention(32, 1, use_rope=False, short_conv=4).double()
    att.init_lookup(std=0.6)
    x = torch.nn.functional.layer_norm(torch.randn(1, 40, 32, dtype=torch.float64), (32,))
    x[0, 35] = x[0, 10]  # step 35 repeats step 10: the lookup should read step 11
    p = att.attention_probs(x)[0, 0]
    assert p[35].argmax() == 11 and p[35, 11] > 0.5
