import numpy as np
import pytest
import torch

from l2world.data.spec import DataSpec
from l2world.models.base import ModelError, copy_state, get_model
from l2world.models.image import ImageModelConfig, gaussian_kl, span_mask
from l2world.models.vae import VAEConfig

VAE_CFG = VAEConfig(resolution=16, latent_dim=8, channels=(8, 8), blocks_per_stage=0,
                    bottleneck_blocks=0, latent_channels=8, groups=4)


def latent_spec(**extra) -> DataSpec:
    return DataSpec("latent", "latent_mean", (8,), "float32", 5, extra={
        "std_key": "latent_std", "vae": {"path": "", "sha256": "", "config": VAE_CFG.to_dict()},
        **extra})


def tiny_model(**cfg):
    torch.manual_seed(0)
    base = dict(d_model=16, n_layers=2, n_heads=2, n_slots=4)
    return get_model("l2world-image").build(ImageModelConfig(**{**base, **cfg}), latent_spec(),
                                            chunk_size=4)


def batch(B=3, T=23, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"latent_mean": torch.randn(B, T, 8, generator=g),
            "latent_std": torch.rand(B, T, 8, generator=g) * 0.5 + 0.05,
            "action": torch.randint(0, 5, (B, T), generator=g)}


def test_segmentwise_forward_equals_one_pass():
    """Block recurrence: segments with the carried state give the same predictions as one
    pass over the whole trajectory, and the same as the recurrent step."""
    m = tiny_model().eval()
    b = batch(T=37)
    s, a = b["latent_mean"], b["action"]
    with torch.no_grad():
        whole, _, _ = m(s, a)
        parts, state = [], None
        for lo in range(0, 37, 10):
            mu, _, state = m(s[:, lo:lo + 10], a[:, lo:lo + 10], state=state)
            parts.append(mu)
        steps, st = [], None
        for t in range(37):
            mu, st = m.step({"latent_mean": s[:, t], "action": a[:, t]}, st)
            steps.append(mu)
    torch.testing.assert_close(torch.cat(parts, 1), whole, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(torch.stack(steps, 1), whole, rtol=1e-4, atol=1e-5)


def test_kl_loss_matches_torch_distributions_and_is_minimised_at_the_target():
    p = torch.distributions.Normal(torch.tensor([0.3, -1.0]), torch.tensor([0.2, 0.7]))
    q = torch.distributions.Normal(torch.tensor([0.1, 0.5]), torch.tensor([0.4, 1.3]))
    ref = torch.distributions.kl_divergence(p, q)
    torch.testing.assert_close(gaussian_kl(p.loc, p.scale, q.loc, q.scale), ref)
    assert float(gaussian_kl(p.loc, p.scale, p.loc, p.scale).abs().max()) < 1e-6


@pytest.mark.slow
def test_training_reduces_the_loss_and_masking_is_training_only():
    m = tiny_model(mask_rate_min=0.2, mask_rate_max=0.5, mask_span_min=2, mask_span_max=5)
    opt = torch.optim.Adam(m.trainable_parameters(), lr=3e-3)
    b = batch(T=16)
    first = None
    for i in range(60):
        loss, logs, _ = m.loss(b, None)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else float(loss)
        assert 0 < logs["masked_fraction"] < 1
    assert float(loss) < 0.75 * first
    assert all(not p.requires_grad for p in m.vae.parameters())
    assert not any(p is q for p in m.trainable_parameters() for q in m.vae.parameters())
    m.eval()  # step never masks: same output whatever the mask config
    x = {"latent_mean": b["latent_mean"][:, 0], "action": b["action"][:, 0]}
    torch.manual_seed(1)
    y1, _ = m.step(x, None)
    torch.manual_seed(2)
    y2, _ = m.step(x, None)
    assert torch.equal(y1, y2)


def test_span_mask_rate_and_spans():
    torch.manual_seed(0)
    rate = torch.tensor([0.0, 0.3, 0.6])
    mask = span_mask(3, 20000, rate, 10, 30)
    frac = mask.float().mean(1)
    assert frac[0] == 0
    assert abs(float(frac[1]) - 0.3) < 0.08 and float(frac[2]) > float(frac[1])
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, mask[1].int().numpy(), 0])))[::2]
    assert runs[:-1].min() >= 10  # spans may merge, never shorter (the last may be cut)


def test_state_copies_are_independent():
    m = tiny_model().eval()
    b = batch(T=5)
    _, st = m.step({"latent_mean": b["latent_mean"][:, 0], "action": b["action"][:, 0]}, None)
    fork = copy_state(st)
    x = {"latent_mean": b["latent_mean"][:, 1], "action": b["action"][:, 1]}
    y1, _ = m.step(x, st)
    y2, _ = m.step(x, fork)
    torch.testing.assert_close(y1, y2)
    assert fork[0][0].data_ptr() != st[0][0].data_ptr()


def test_frames_path_encodes_with_the_frozen_vae_and_reports_psnr():
    m = tiny_model().eval()
    frames = torch.randint(0, 256, (2, 3, 16, 16, 3), dtype=torch.uint8)
    a = torch.randint(0, 5, (2, 3))
    pred, st = m.step({"frames": frames[:, 0], "action": a[:, 0]}, None)
    err = m.errors(pred, {"frames": frames[:, 0], "action": a[:, 0]},
                   {"frames": frames[:, 1], "action": a[:, 1]})
    assert set(err) == {"latent_mse", "psnr", "pixel_mse", "ssim", "psnr_copy_last", "psnr_vae"}
    ref = 10 * torch.log10(1 / err["pixel_mse"])
    torch.testing.assert_close(err["psnr"], ref)
    spec = DataSpec("image", "frames", (32, 32, 3), "uint8", 5)
    with pytest.raises(ModelError, match="do not fit"):
        m.eval_keys(spec)
    with pytest.raises(ModelError, match="latent store"):
        get_model("l2world-image").check_spec(spec, "train")


def test_bad_model_config_is_refused_naming_the_key():
    with pytest.raises(ModelError, match="model.mask_rate_min/max"):
        ImageModelConfig(mask_rate_min=0.5, mask_rate_max=0.2)
    with pytest.raises(ModelError, match="model.loss"):
        ImageModelConfig(loss="l1")


@pytest.mark.slow
def test_100k_step_recurrent_rollout_stays_finite():
    """Feeding its own predictions back for 100K steps: the state and outputs stay finite."""
    m = tiny_model().eval()
    s = torch.randn(2, 8)
    st = None
    g = torch.Generator().manual_seed(0)
    actions = torch.randint(0, 5, (100_000, 2), generator=g)
    for t in range(100_000):
        s, st = m.step({"latent_mean": s, "action": actions[t]}, st)
        if t % 10_000 == 0:
            assert torch.isfinite(s).all()
    assert torch.isfinite(s).all()
    assert all(torch.isfinite(x).all() for layer in st for x in layer)


def test_long_memory_heads_start_with_long_half_lives_and_keep_parity():
    m = tiny_model(long_memory_heads=1)
    gsa = m.seq.blocks[0].mixer
    x = torch.randn(4, 16)
    g = gsa._inputs(x)[0][4]  # log forget gates [4, H, M]
    half_life = torch.log(torch.tensor(0.5)) / g
    assert half_life[:, 0].min() > 1000 and half_life[:, 1].max() < 100
    b = batch(T=21)
    with torch.no_grad():
        whole, _, _ = m.eval()(b["latent_mean"], b["action"])
        st, steps = None, []
        for t in range(21):
            mu, st = m.step({"latent_mean": b["latent_mean"][:, t], "action": b["action"][:, t]},
                            st)
            steps.append(mu)
    torch.testing.assert_close(torch.stack(steps, 1), whole, rtol=1e-4, atol=1e-5)
