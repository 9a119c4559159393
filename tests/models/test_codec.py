"""The observation codecs (models/codec.py): raw normalisation and latent encoding against
direct formulas, the feedback round trip, batched encoding for any chunk, the frozen VAE, and
the state-dict keys of every model that owns a codec (the VAE under vae.*, nothing else)."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from l2world.data.spec import DataSpec, cartpole_spec
from l2world.models.base import ModelError, get_model
from l2world.models.codec import FrozenVAE, LatentCodec, RawCodec, make_codec
from l2world.models.vae import VAE, VAEConfig

VAE_CFG = VAEConfig(resolution=16, latent_dim=8, channels=(8, 8), blocks_per_stage=0,
                    bottleneck_blocks=0, latent_channels=8, groups=4)
LATENT = DataSpec("latent", "latent_mean", (8,), "float32", 5, extra={
    "std_key": "latent_std", "vae": {"path": "", "sha256": "", "config": VAE_CFG.to_dict()}})
FRAMES = DataSpec("image", "frames", (16, 16, 3), "uint8", 5)
SCALE = np.array([0.3, 0.4, 0.05, 0.4])


def raw_steps(g, B=4, copy_last=False):
    spec = cartpole_spec()
    if copy_last:
        spec = replace(spec, extra={"references": ["copy_last"]})
    x = {"obs": torch.randn(B, 4, generator=g), "action": torch.randint(0, 2, (B,), generator=g),
         "reset": torch.tensor([True, False, False, True]),
         "terminated": torch.tensor([False, True, False, False])}
    xn = {**x, "obs": torch.randn(B, 4, generator=g)}
    return spec, x, xn


def test_raw_errors_are_the_normalised_mse_nan_after_an_episode_end():
    g = torch.Generator().manual_seed(0)
    spec, x, xn = raw_steps(g, copy_last=True)
    codec = RawCodec(spec)
    pred = torch.randn(4, 4, generator=g)
    err = codec.errors(pred, x, xn)
    o, on, p = x["obs"].numpy(), xn["obs"].numpy(), pred.numpy()
    mse = ((p - on / SCALE) ** 2).mean(-1)  # cart-pole: mean 0
    copy = ((o / SCALE - on / SCALE) ** 2).mean(-1)
    ended = x["terminated"].numpy()
    np.testing.assert_allclose(err["mse"][~ended], mse[~ended], rtol=1e-5)
    np.testing.assert_allclose(err["mse_copy_last"][~ended], copy[~ended], rtol=1e-5)
    assert torch.isnan(err["mse"][ended]).all() and torch.isnan(err["mse_copy_last"][ended]).all()
    assert set(RawCodec(cartpole_spec()).errors(pred, x, xn)) == {"mse"}


def test_raw_observation_and_feedback_invert_each_other():
    g = torch.Generator().manual_seed(1)
    spec, x, xn = raw_steps(g)
    codec = RawCodec(spec)
    z = codec.observation(x)
    np.testing.assert_allclose(z.numpy(), x["obs"].numpy() / SCALE, rtol=1e-6)
    fb = codec.feedback(z, xn)
    torch.testing.assert_close(fb["obs"], x["obs"])  # back in o units
    assert not fb["reset"].any()  # the predicted state continues the episode
    assert fb["action"] is xn["action"] and fb["terminated"] is xn["terminated"]


def test_raw_eval_keys_refuse_other_shapes_and_kinds():
    codec = RawCodec(cartpole_spec())
    assert codec.eval_keys(cartpole_spec()) == ("obs", "action", "reset", "terminated")
    wide = DataSpec("raw", "obs", (6,), "float32", 2)
    with pytest.raises(ModelError, match=r"\[6\] obs / 2 actions do not fit"):
        codec.eval_keys(wide)
    with pytest.raises(ModelError, match="cannot evaluate image data"):
        codec.eval_keys(FRAMES)


def frames(g, B=3, T=5):
    return torch.randint(0, 256, (B, T, 16, 16, 3), dtype=torch.uint8, generator=g)


def latent_codec(seed=0) -> LatentCodec:
    torch.manual_seed(seed)
    return LatentCodec(LATENT)


def test_latent_errors_match_direct_formulas():
    g = torch.Generator().manual_seed(2)
    codec = latent_codec()
    f = frames(g, T=2)
    x, xn = {"frames": f[:, 0]}, {"frames": f[:, 1]}
    pred = torch.randn(3, 8, generator=g)
    err = codec.errors(pred, x, xn)
    vae = codec.vae
    truth = f[:, 1].permute(0, 3, 1, 2).float() / 255
    with torch.no_grad():
        target = vae.encode(truth)[0]
        img, recon = vae.decode(pred), vae.decode(target)

    def psnr(a, b):
        return 10 * torch.log10(1 / ((a - b) ** 2).flatten(1).mean(1))

    torch.testing.assert_close(err["latent_mse"], ((pred - target) ** 2).mean(-1))
    torch.testing.assert_close(err["pixel_mse"], ((img - truth) ** 2).flatten(1).mean(1))
    torch.testing.assert_close(err["psnr"], psnr(img, truth))
    torch.testing.assert_close(err["psnr_vae"], psnr(recon, truth))
    torch.testing.assert_close(err["psnr_copy_last"],
                               psnr(f[:, 0].permute(0, 3, 1, 2).float() / 255, truth))
    assert ((err["ssim"] > -1) & (err["ssim"] < 1)).all()
    same = codec.errors(target, x, {"frames": f[:, 1]})
    torch.testing.assert_close(same["latent_mse"], torch.zeros(3))
    # on a latent store (no frames): the latent MSE alone
    assert set(codec.errors(pred, {"latent_mean": target}, {"latent_mean": target})) == {
        "latent_mse"}


@pytest.mark.parametrize("chunk", [1, 4, 15, 512])
def test_prepare_inputs_encodes_every_frame_as_one_step_would_for_any_chunk(chunk):
    g = torch.Generator().manual_seed(3)
    codec = latent_codec()
    x = {"frames": frames(g), "action": torch.zeros(3, 5, dtype=torch.long)}
    z = codec.prepare_inputs(x, chunk)["latent_mean"]
    assert z.shape == (3, 5, 8)
    with torch.no_grad():
        for t in range(5):
            torch.testing.assert_close(z[:, t], codec.observation({"frames": x["frames"][:, t]}),
                                       rtol=1e-5, atol=1e-6)
    assert codec.prepare_inputs({"latent_mean": z}) == {"latent_mean": z}  # already encoded


def test_latent_feedback_and_eval_keys():
    codec = latent_codec()
    pred, a = torch.randn(3, 8), torch.tensor([1, 2, 3])
    x_true = {"frames": torch.zeros(3, 16, 16, 3, dtype=torch.uint8), "action": a}
    fb = codec.feedback(pred, x_true)
    assert set(fb) == {"latent_mean", "action"} and fb["latent_mean"] is pred
    assert torch.equal(codec.observation(fb), pred)  # the next step reads it, not the frames
    assert codec.eval_keys(FRAMES) == ("frames", "action")
    with pytest.raises(ModelError, match=r"do not fit the model's VAE \(16x16\)"):
        codec.eval_keys(DataSpec("image", "frames", (32, 32, 3), "uint8", 5))
    with pytest.raises(ModelError, match="evaluation data has 9 actions"):
        codec.eval_keys(DataSpec("image", "frames", (16, 16, 3), "uint8", 9))


def test_frozen_vae_never_trains_and_has_no_gradients():
    vae = FrozenVAE(VAE_CFG)
    vae.train()
    assert not vae.training and not any(m.training for m in vae.modules())
    assert not any(p.requires_grad for p in vae.parameters())
    assert list(vae.state_dict()) == list(VAE(VAE_CFG).state_dict())


def test_make_codec_and_the_baselines_spec_check():
    assert isinstance(make_codec(LATENT), LatentCodec) and make_codec(LATENT).latent
    raw = make_codec(cartpole_spec())
    assert isinstance(raw, RawCodec) and not raw.latent and raw.vae is None
    dreamer = get_model("dreamer")
    dreamer.check_spec(FRAMES, "eval")  # frames of the mazes of a latent store
    with pytest.raises(ModelError, match="dreamer trains on raw vector observations or a latent"):
        dreamer.check_spec(FRAMES, "train")
    m = dreamer.build(dreamer.Config(**dreamer.presets["tiny"]), cartpole_spec())
    x = {"action": torch.zeros(2, 3)}
    assert not m.flag(x, "reset").any() and m.flag({**x, "reset": torch.ones(2, 3)}, "reset").all()


# (model, preset, spec) of every built-in model that owns a codec
CASES = [("l2world-raw", "tiny", cartpole_spec()), ("l2world-image", "maze-tiny", LATENT),
         ("dreamer", "tiny", cartpole_spec()), ("dreamer", "maze-tiny", LATENT),
         ("nwm", "tiny", cartpole_spec()), ("nwm", "maze-tiny", LATENT)]


@pytest.mark.parametrize("name,preset,spec", CASES,
                         ids=[f"{c[0]}-{c[2].obs_kind}" for c in CASES])
def test_the_codec_adds_no_state_dict_keys_and_the_vae_keeps_vae_keys(name, preset, spec):
    """Checkpoints written before the codec load unchanged: the frozen VAE's weights are the
    model's vae.* keys, and the codec's normalisation is not saved."""
    cls = get_model(name)
    m = cls.build(cls.Config(**cls.presets[preset]), spec)
    keys = list(m.state_dict())
    assert not any(k.startswith("codec.") for k in keys)
    vae_keys = [k for k in keys if k.startswith("vae.")]
    if spec.obs_kind == "latent":
        assert m.vae is m.codec.vae
        assert vae_keys == ["vae." + k for k in VAE(VAE_CFG).state_dict()]
    else:
        assert vae_keys == [] and getattr(m, "vae", None) is None
    m.train()
    if spec.obs_kind == "latent":
        assert not m.vae.training
    m.double()  # the codec's tensors move with the model
    if spec.obs_kind == "raw":
        assert m.codec.obs_scale.dtype == torch.float64
    else:
        assert next(m.codec.vae.parameters()).dtype == torch.float64
