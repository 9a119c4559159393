"""The recall head (models.recall): the training form over one segment, over carried segments
and the step form agree; an exact earlier match is copied; with nothing to match the base
prediction stands; the head trains (its gradients reach P, beta and tau)."""

import pytest
import torch

from l2world.data.spec import DataSpec
from l2world.models.recall import RecallHead
from l2world.models.world_model import RawWorldModel, WorldModelConfig


def _inputs(B=2, T=23, O=5, A=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(B, T, O, generator=g, dtype=torch.float64)
    a = torch.randint(0, A, (B, T), generator=g)
    base = torch.randn(B, T, O, generator=g, dtype=torch.float64)
    return z, a, base


def _head(O=5, A=3, beta=0.7):
    return RecallHead(O, A, beta=beta).double()


@pytest.mark.parametrize("cuts", [[23], [1, 22], [7, 9, 7], [5, 1, 1, 16]])
def test_segments_equal_one_pass(cuts):
    z, a, base = _inputs()
    head = _head()
    full, _ = head(z, a, base)
    outs, state, t = [], None, 0
    for n in cuts:
        y, state = head(z[:, t:t + n], a[:, t:t + n], base[:, t:t + n], state)
        outs.append(y)
        t += n
    torch.testing.assert_close(torch.cat(outs, 1), full, rtol=1e-10, atol=1e-10)


def test_gradients_equal_over_carried_segments():
    z, a, base = _inputs()
    grads = []
    for cuts in ([23], [8, 15]):
        head = _head()
        base_ = base.clone().requires_grad_()
        outs, state, t = [], None, 0
        for n in cuts:
            y, state = head(z[:, t:t + n], a[:, t:t + n], base_[:, t:t + n], state)
            outs.append(y)
            t += n
        (torch.cat(outs, 1) ** 2).sum().backward()
        grads.append([base_.grad] + [p.grad for p in head.parameters()])
    for g1, g2 in zip(*grads):
        torch.testing.assert_close(g1, g2, rtol=1e-9, atol=1e-9)
    assert all(g.abs().sum() > 0 for g in grads[0][1:]), "P, beta and tau get gradients"


def test_exact_match_is_copied_and_new_steps_keep_the_base():
    O, A = 4, 3
    head = RecallHead(O, A, beta=50.0, tau=1.0).double()
    g = torch.Generator().manual_seed(1)
    views = torch.randn(6, O, generator=g, dtype=torch.float64) * 3
    # a route 0 1 2 3 4 5, then back at view 1 with the same action as the first time
    z = torch.stack([views[i] for i in (0, 1, 2, 3, 4, 5, 1)])[None]
    a = torch.tensor([[0, 1, 2, 0, 1, 2, 1]])
    base = torch.zeros(1, 7, O, dtype=torch.float64)
    y, _ = head(z, a, base)
    torch.testing.assert_close(y[0, 6], views[2])  # what followed (view 1, action 1) before
    torch.testing.assert_close(y[0, :6], base[0, :6])  # nothing matched: the base stands


def _model(recall=True, seed=0):
    torch.manual_seed(seed)
    spec = DataSpec(obs_kind="raw", obs_key="obs", obs_shape=(6,), obs_dtype="float32",
                    n_actions=3, action_key="action")
    cfg = WorldModelConfig(d_model=16, n_layers=2, n_heads=2, n_slots=4, recall_head=recall)
    return RawWorldModel(cfg, spec, chunk_size=4).double().eval()


def test_world_model_step_equals_chunk_with_the_recall_head():
    m = _model()
    g = torch.Generator().manual_seed(2)
    obs = torch.rand(2, 13, 6, generator=g, dtype=torch.float64)
    act = torch.randint(0, 3, (2, 13), generator=g)
    reset = torch.zeros(2, 13, dtype=torch.long)
    with torch.no_grad():
        full, _ = m(obs, act, reset)
    state, steps = None, []
    for t in range(13):
        y, state = m.step({"obs": obs[:, t], "action": act[:, t]}, state)
        steps.append(y)
    torch.testing.assert_close(torch.stack(steps, 1), full, rtol=1e-9, atol=1e-9)
    assert set(m.memory_features(state)) == {1, 2}


def test_bad_beta_is_refused():
    with pytest.raises(Exception, match="beta and tau"):
        RecallHead(3, 2, beta=0.0)
