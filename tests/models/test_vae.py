import pytest
import torch

from l2world.config import ConfigError, build
from l2world.models.vae import (VAE, VAEConfig, frames_to_input, kl_standard_normal, n_params,
                                psnr, vae_loss)
from l2world.train.vae_config import PRESETS, VAETrainConfig


def tiny() -> VAEConfig:
    return build(VAETrainConfig, PRESETS, ["tiny"]).model_config()


def test_shapes_ranges_and_std_positive():
    cfg = tiny()
    vae = VAE(cfg).eval()
    x = torch.rand(5, 3, cfg.resolution, cfg.resolution)
    mean, std = vae.encode(x)
    assert mean.shape == std.shape == (5, cfg.latent_dim)
    assert (std > 0).all()
    img = vae.decode(torch.randn(7, cfg.latent_dim) * 3)
    assert img.shape == (7, 3, cfg.resolution, cfg.resolution)
    assert img.min() >= 0 and img.max() <= 1


def test_encode_of_a_frame_does_not_depend_on_its_batch():
    """GroupNorm, not BatchNorm: a latent store's codes are the same whatever the batching."""
    vae = VAE(tiny()).eval()
    x = torch.rand(6, 3, 16, 16)
    torch.testing.assert_close(vae.encode(x[2:3])[0], vae.encode(x)[0][2:3], atol=1e-5, rtol=0)


def test_frames_to_input_layout_and_scale():
    frames = torch.randint(0, 256, (2, 4, 16, 16, 3), dtype=torch.uint8)
    x = frames_to_input(frames)
    assert x.shape == (2, 4, 3, 16, 16) and x.dtype == torch.float32
    assert torch.equal(x[1, 2, 0], frames[1, 2, :, :, 0].float() / 255)
    assert x.max() <= 1 and x.min() >= 0
    with pytest.raises(Exception, match="uint8"):
        frames_to_input(frames.float())


def test_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(4, 9, generator=g) * 2
    std = torch.rand(4, 9, generator=g) * 3 + 0.01
    ref = torch.distributions.kl_divergence(
        torch.distributions.Normal(mean, std), torch.distributions.Normal(0.0, 1.0)).sum(-1)
    torch.testing.assert_close(kl_standard_normal(mean, std), ref)


def test_loss_is_pixel_mse_plus_weighted_kl():
    vae = VAE(tiny())
    x = torch.rand(3, 3, 16, 16)
    torch.manual_seed(1)
    loss0, parts0 = vae_loss(vae, x, 0.0)
    torch.manual_seed(1)
    loss1, parts1 = vae_loss(vae, x, 0.5)
    assert parts0 == parts1
    assert float(loss0.detach()) == pytest.approx(parts0["mse"], rel=1e-6)
    assert float(loss1.detach()) == pytest.approx(parts1["mse"] + 0.5 * parts1["kl"], rel=1e-6)


def test_psnr_per_frame_peak_one():
    a = torch.zeros(2, 3, 4, 4)
    b = a.clone()
    b[0] += 0.1  # mse 0.01 -> 20 dB
    b[1] += 0.01  # mse 1e-4 -> 40 dB
    torch.testing.assert_close(psnr(b, a), torch.tensor([20.0, 40.0]))


def test_channels_last_gives_the_same_outputs():
    vae = VAE(tiny()).eval()
    x = torch.rand(4, 3, 16, 16)
    m, s = vae.encode(x)
    vcl = VAE(tiny()).eval()
    vcl.load_state_dict(vae.state_dict())
    vcl = vcl.to(memory_format=torch.channels_last)
    m2, s2 = vcl.encode(x.contiguous(memory_format=torch.channels_last))
    torch.testing.assert_close(m, m2, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(vae.decode(m), vcl.decode(m), atol=1e-4, rtol=1e-4)


def test_paper_preset_structure():
    """Appendix B.2: encoder 9 convs + 8 residual blocks; decoder 1 conv, 8 blocks, 3
    transposed convs; D = 1024 at 128x128."""
    cfg = build(VAETrainConfig, PRESETS, ["maze-paper"]).model_config()
    vae = VAE(cfg)
    kinds = lambda m, t: sum(type(x) is t for x in m.modules())  # noqa: E731
    from l2world.models.vae import ResBlock
    enc_convs = sum(type(x) is torch.nn.Conv2d for x in vae.encoder.children())
    dec_convs = sum(type(x) is torch.nn.Conv2d for x in vae.decoder.children())
    assert (enc_convs, kinds(vae.encoder, ResBlock)) == (9, 8)
    assert (dec_convs, kinds(vae.decoder, ResBlock), kinds(vae.decoder, torch.nn.ConvTranspose2d)) \
        == (1, 8, 3)
    assert (cfg.resolution, cfg.latent_dim) == (128, 1024)
    assert 40e6 < n_params(vae) < 70e6  # reference code: about 56 M


@pytest.mark.parametrize("override, key", [
    ({"latent_dim": 0}, "latent_dim"),
    ({"resolution": 18}, "resolution"),
    ({"batch_size": 0}, "batch_size"),
    ({"holdout_frac": 1.0}, "holdout_frac"),
    ({"lr": -1.0}, "lr"),
    ({"groups": 3}, "groups"),
])
def test_bad_config_value_names_the_key(override, key):
    with pytest.raises(ConfigError, match=key):
        build(VAETrainConfig, PRESETS, ["tiny"], override)


def test_unknown_key_and_preset_are_refused():
    with pytest.raises(ConfigError, match="latent_dims"):
        build(VAETrainConfig, PRESETS, ["tiny"], ["latent_dims=3"])
    with pytest.raises(ConfigError, match="cpu128"):
        build(VAETrainConfig, PRESETS, ["cpu128"])
