"""The NWM-style diffusion baseline: DDIM inverts the schedule, the loss falls on a toy set, the
window forgets frame t-5, evaluation uses the EMA weights, bad configs."""

import pytest
import torch

from l2world.data.spec import cartpole_spec
from l2world.models.base import ModelError, copy_state, get_model
from l2world.models.cdit import Diffusion
from l2world.models.nwm import NWMConfig

TINY = dict(dit_width=16, dit_depth=1, dit_heads=2, dit_tokens=2, sample_steps=4,
            ema_decay=0.9)


def tiny_model(randomise=False, **cfg):
    torch.manual_seed(0)
    m = get_model("nwm").build(NWMConfig(**{**TINY, **cfg}), cartpole_spec())
    if randomise:  # adaLN-Zero starts as a constant map; give every weight a value
        with torch.no_grad():
            for p in m.net.parameters():
                p.normal_(0, 0.3)
            m.ema.load_state_dict(m.net.state_dict())
    return m.eval()


def steps(T=8, B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    no = torch.zeros(B, dtype=torch.bool)
    return [{"obs": 0.2 * torch.randn(B, 4, generator=g), "reset": no, "terminated": no,
             "action": torch.randint(0, 2, (B,), generator=g)} for _ in range(T)]


def predict(m, xs):
    state = None
    for x in xs:
        pred, state = m.step(x, state)
    return pred, state


def test_ddim_with_the_true_noise_recovers_the_data():
    """eps_fn that returns the exact noise of x_tau: DDIM lands on x_0 for any step count."""
    d = Diffusion(1000)
    x0 = torch.randn(3, 5)
    for n in (1, 7, 50):
        noise = torch.randn(3, 5)
        eps_fn = lambda x, tau: (x - d.abar[tau].sqrt()[:, None] * x0) / (  # noqa: E731
            1 - d.abar[tau])[:, None].sqrt()
        torch.testing.assert_close(d.ddim(eps_fn, noise, n), x0, atol=1e-4, rtol=1e-4)


def test_ddim_clip_bounds_every_estimate_of_x0():
    d, noise = Diffusion(1000), torch.randn(3, 5)
    wild = lambda x, tau: torch.full_like(x, 50.0)  # noqa: E731  (a diverging denoiser)
    assert d.ddim(wild, noise, 5).abs().max() > 100
    assert d.ddim(wild, noise, 5, clip=3.0).abs().max() <= 3.0


def test_the_window_forgets_frame_t_minus_5():
    m = tiny_model(randomise=True)
    xs = steps(T=8)
    base, _ = predict(m, xs)  # prediction of o_9 from o_5..o_8 (steps 4..7)
    old = [dict(x) for x in xs]
    old[3]["obs"] = old[3]["obs"] + 3.0  # o_4 = o_{t-4} when t = 8: outside the 4-frame window
    old[2]["obs"] = old[2]["obs"] - 3.0
    torch.testing.assert_close(predict(m, old)[0], base, rtol=0, atol=0)
    inside = [dict(x) for x in xs]
    inside[4]["obs"] = inside[4]["obs"] + 3.0  # o_{t-3}: inside
    assert not torch.allclose(predict(m, inside)[0], base)


def test_evaluation_uses_the_ema_weights():
    m = tiny_model(randomise=True)
    xs = steps(T=3)
    base, _ = predict(m, xs)
    with torch.no_grad():
        for p in m.net.parameters():
            p.add_(1.0)
    torch.testing.assert_close(predict(m, xs)[0], base, rtol=0, atol=0)
    with torch.no_grad():
        for p in m.ema.parameters():
            p.add_(1.0)
    assert not torch.allclose(predict(m, xs)[0], base)


def test_ema_update_at_the_first_segment_of_each_step():
    m = tiny_model().train()
    xs = steps(T=5)
    batch = {k: torch.stack([x[k] for x in xs], 1) for k in xs[0]}
    with torch.no_grad():
        for p in m.net.parameters():
            p.add_(1.0)
    for n, d in ((0, 0.1), (5, 0.4), (100, 0.9)):  # warm-up, then ema_decay = 0.9
        m.ema_updates.fill_(n)
        before = [e.clone() for e in m.ema.parameters()]
        _, _, state = m.loss(batch, None)
        for b, e, p in zip(before, m.ema.parameters(), m.net.parameters()):
            torch.testing.assert_close(e, d * b + (1 - d) * p)
        assert int(m.ema_updates) == n + 1
    after = [e.clone() for e in m.ema.parameters()]
    m.loss(batch, state)  # a later segment of the same step: no update
    assert all(torch.equal(a, e) for a, e in zip(after, m.ema.parameters()))


def test_the_carried_window_continues_the_stream():
    """Training with the window carried from segment to segment sees the same contexts as
    step: the state after a segment is the step state after the same inputs."""
    m = tiny_model(randomise=True)
    xs = steps(T=7)
    batch = {k: torch.stack([x[k] for x in xs], 1) for k in xs[0]}
    _, _, state = m.loss(batch, None)
    _, ref = predict(m, xs[:-1])
    for a, b in zip(state, ref):
        torch.testing.assert_close(a, b.to(a.dtype))


@pytest.mark.slow
def test_diffusion_loss_falls_on_a_toy_set():
    """A deterministic toy dynamic (o_{t+1} = 0.9 o_t + action offset): 150 Adam steps lower
    the held-out DDPM loss (fixed diffusion steps and noise) well below its start."""
    torch.manual_seed(0)
    m = tiny_model(dit_width=32, dit_tokens=1).train()
    g = torch.Generator().manual_seed(1)
    B, T = 16, 9
    a = torch.randint(0, 2, (B, T), generator=g)
    obs = [torch.randn(B, 4, generator=g)]
    for t in range(T - 1):
        obs.append(0.9 * obs[-1] + 0.3 * (2 * a[:, t, None].float() - 1))
    batch = {"obs": torch.stack(obs, 1) * 0.3, "action": a,
             "reset": torch.zeros(B, T, dtype=torch.bool),
             "terminated": torch.zeros(B, T, dtype=torch.bool)}

    def held_out():
        with torch.random.fork_rng(), torch.no_grad():
            torch.manual_seed(123)
            return float(m.loss(batch, (batch["obs"][:, :4] * 0 + batch["obs"][:, :1],
                                        torch.full((B, 4), 2), torch.zeros(B, 4)))[0])

    opt = torch.optim.Adam(m.net.parameters(), lr=3e-3)
    start = held_out()
    for _ in range(150):
        loss, _, _ = m.loss(batch, None)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert held_out() < 0.5 * start


@pytest.mark.parametrize("bad, match", [
    (dict(dit_width=15), "divisible"), (dict(sample_steps=2000), "sample_steps"),
    (dict(ema_decay=1.0), "ema_decay"), (dict(context_frames=0), "context_frames"),
    (dict(x0_clip=-1.0), "x0_clip")])
def test_bad_config_is_a_model_error(bad, match):
    with pytest.raises(ModelError, match=match):
        NWMConfig(**{**TINY, **bad})


def test_tokens_must_divide_the_observation():
    with pytest.raises(ModelError, match="dit_tokens=3 does not divide the observation size 4"):
        get_model("nwm").build(NWMConfig(**{**TINY, "dit_tokens": 3}), cartpole_spec())


def test_forked_state_is_independent():
    m = tiny_model(randomise=True)
    xs = steps(T=4)
    _, state = predict(m, xs[:3])
    fork = copy_state(state)
    m.step(xs[3], fork)
    assert all(torch.equal(a, b) for a, b in zip(state, predict(m, xs[:3])[1]))


def test_memory_features_are_the_last_four_observations():
    """diagnose memory-map reads the window: the last 4 inputs (model units), nothing older."""
    m = tiny_model()
    xs = steps(T=7)
    _, state = predict(m, xs)
    feats = m.memory_features(state)[1]
    last4 = torch.stack([m._inputs(x)[0] for x in xs[-4:]], 1)  # [B, 4, O]
    assert feats.shape == (2, 4 * last4.shape[-1])
    torch.testing.assert_close(feats, last4.flatten(1))
