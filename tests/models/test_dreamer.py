"""The DreamerV3 RSSM baseline: KL balancing, unimix, straight-through samples, symlog, the
open-loop prior rollout and bad configs."""

import pytest
import torch

from l2world.data.spec import cartpole_spec
from l2world.models.base import ModelError, copy_state, get_model
from l2world.models.dreamer import DreamerConfig
from l2world.models.rssm import (categorical_kl, kl_balance, sample_st, symexp, symlog,
                                 unimix_logits)

TINY = dict(deter=16, hidden=8, stoch=3, classes=4, blocks=2, mlp_layers=1)


def tiny_model(**cfg):
    torch.manual_seed(0)
    return get_model("dreamer").build(DreamerConfig(**{**TINY, **cfg}), cartpole_spec()).eval()


def steps(T=6, B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    no = torch.zeros(B, dtype=torch.bool)
    return [{"obs": 0.2 * torch.randn(B, 4, generator=g), "reset": no, "terminated": no,
             "action": torch.randint(0, 2, (B,), generator=g)} for _ in range(T)]


def test_kl_terms_are_zero_when_prior_and_posterior_agree():
    logits = unimix_logits(torch.randn(5, 3, 4, requires_grad=True), 0.01)
    loss, dyn, rep = kl_balance(logits, logits.detach().clone().requires_grad_(), 1.0, 0.5, 0.1)
    torch.testing.assert_close(dyn, torch.zeros(5), atol=1e-6, rtol=0)
    torch.testing.assert_close(rep, torch.zeros(5), atol=1e-6, rtol=0)
    # both terms sit at the free-nats floor: 0.5 * 1 + 0.1 * 1, and send no gradient
    torch.testing.assert_close(loss, torch.full((5,), 0.6))
    post = torch.randn(5, 3, 4, requires_grad=True)
    loss, _, _ = kl_balance(post, post.detach(), 1.0, 0.5, 0.1)
    loss.sum().backward()
    assert torch.count_nonzero(post.grad) == 0


@pytest.mark.slow
def test_kl_balance_matches_torch_and_splits_gradients():
    p, q = torch.randn(5, 3, 4, requires_grad=True), torch.randn(5, 3, 4, requires_grad=True)
    ref = torch.distributions.kl_divergence(torch.distributions.Categorical(logits=p),
                                            torch.distributions.Categorical(logits=q)).sum(-1)
    torch.testing.assert_close(categorical_kl(p, q), ref)
    loss, dyn, rep = kl_balance(p, q, 0.0, 0.5, 0.0)  # only the dynamics term
    loss.sum().backward()
    assert p.grad is None or torch.count_nonzero(p.grad) == 0  # dyn trains the prior only
    assert torch.count_nonzero(q.grad) > 0
    torch.testing.assert_close(dyn, rep)


def test_unimix_keeps_every_class_probability_above_its_share():
    probs = unimix_logits(torch.tensor([[50.0, -50.0, -50.0, -50.0]]), 0.01).exp()
    assert probs.min() >= 0.01 / 4 - 1e-7
    torch.testing.assert_close(probs.sum(-1), torch.ones(1))


def test_straight_through_sample_is_one_hot_with_the_gradient_of_probs():
    logits = torch.randn(64, 3, 4, requires_grad=True)
    w = torch.randn(64, 3, 4)
    z = sample_st(logits)
    torch.testing.assert_close(z.detach(), torch.nn.functional.one_hot(z.detach().argmax(-1), 4)
                               .float())
    (z * w).sum().backward()
    ref = logits.detach().requires_grad_()
    (torch.softmax(ref, -1) * w).sum().backward()
    torch.testing.assert_close(logits.grad, ref.grad)


def test_samples_follow_the_categorical():
    torch.manual_seed(0)
    logits = torch.log(torch.tensor([0.1, 0.2, 0.3, 0.4])).expand(20000, 1, 4)
    freq = sample_st(logits).detach().mean((0, 1))
    torch.testing.assert_close(freq, torch.tensor([0.1, 0.2, 0.3, 0.4]), atol=0.015, rtol=0)


def test_symexp_inverts_symlog():
    x = torch.tensor([-1e3, -2.0, -1e-3, 0.0, 0.5, 40.0])
    torch.testing.assert_close(symexp(symlog(x)), x)


def test_rollout_steps_the_prior_and_ignores_the_fed_back_observation():
    """k > 1: the input from as_input continues from the prior's latent, so the observation it
    carries does not matter; a real observation at the same step does."""
    m = tiny_model()
    xs = steps()
    state = None
    for x in xs[:3]:
        pred, state = m.step(x, state)
    fed = m.as_input(pred, xs[3])
    other = {**fed, "obs": fed["obs"] + 5.0}
    a, _ = m.step(fed, copy_state(state))
    b, _ = m.step(other, copy_state(state))
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    c, _ = m.step({**xs[3], "obs": xs[3]["obs"] + 5.0}, copy_state(state))
    d, _ = m.step(xs[3], copy_state(state))
    assert not torch.allclose(c, d)


def test_loss_masks_the_kl_of_steps_after_an_episode_end():
    m = tiny_model().train()
    xs = steps(T=5, B=3)
    batch = {k: torch.stack([x[k] for x in xs], 1) for k in xs[0]}
    ends = {**batch, "terminated": torch.ones_like(batch["terminated"])}
    torch.manual_seed(1)
    full, logs, _ = m.loss(batch, None)
    torch.manual_seed(1)
    masked, _, _ = m.loss(ends, None)
    torch.testing.assert_close(masked, torch.tensor(logs["recon"]))
    assert full > masked  # the KL terms (>= 0.6 at the free-nats floor) are gone


@pytest.mark.parametrize("bad, match", [
    (dict(deter=15), "divisible"), (dict(unimix=1.0), "unimix"), (dict(stoch=0), "stoch"),
    (dict(free_nats=-1), "free_nats")])
def test_bad_config_is_a_model_error(bad, match):
    with pytest.raises(ModelError, match=match):
        DreamerConfig(**{**TINY, **bad})


def test_memory_features_are_the_deterministic_state():
    m = tiny_model()
    state = None
    with torch.no_grad():
        for x in steps():
            _, state = m.step(x, state)
    feats = m.memory_features(state)
    assert set(feats) == {1} and feats[1].shape == (2, m.cfg.deter)
    assert feats[1] is state[0] and feats[1].abs().sum() > 0  # it has moved from zeros
