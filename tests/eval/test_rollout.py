"""The forked k-step evaluation (eval/rollout.py) against a naive re-run of every prefix, for
every registered model; the stream is not disturbed by the forks; episode ends mask k-step
targets; bad settings are refused."""

import numpy as np
import pytest
import torch

from helpers import tiny_config
from l2world.data.spec import DataSpec, cartpole_spec
from l2world.eval.evaluate import EvalConfig, EvalError
from l2world.eval.rollout import mask_invalid, naive_rollouts, stream_rollouts
from l2world.models.base import ModelError, WorldModel, model_names
from l2world.models.vae import VAEConfig
from l2world.runs import build_model

L = 23  # odd trajectory length: contexts 1, 4, 9, 17 with k up to 5 partly do not fit
CONTEXTS, HORIZONS = (1, 4, 9, 17, 100), (1, 2, 3, 5)


def _raw():
    torch.manual_seed(0)
    model = build_model(tiny_config(), cartpole_spec()).eval()
    with torch.no_grad():  # a decoder that predicts a change (it starts at zero)
        model.obs_dec.weight.normal_(0, 0.3)
    g = torch.Generator().manual_seed(1)
    term = torch.zeros(5, L, dtype=torch.bool)
    term[1, 6] = term[3, 15] = True  # episode ends inside the rollouts from T = 4 and 9
    reset = torch.zeros_like(term)
    reset[:, 1:] = term[:, :-1]
    x = {"obs": torch.randn(5, L, 4, generator=g) * 0.3,
         "action": torch.randint(0, 2, (5, L), generator=g), "reset": reset, "terminated": term}
    return model, x


def _image():
    torch.manual_seed(0)
    vae = VAEConfig(resolution=16, latent_dim=8, channels=(8, 8), blocks_per_stage=1,
                    bottleneck_blocks=1, latent_channels=8, groups=4)
    spec = DataSpec("latent", "latent_mean", (8,), "float32", 5,
                    extra={"vae": {"config": vae.__dict__, "path": "", "sha256": ""}})
    model = build_model(tiny_config("l2world-image", ("maze-tiny",)), spec).eval()
    with torch.no_grad():  # a head that predicts something other than zeros
        model.head.weight.normal_(0, 0.3)
    g = torch.Generator().manual_seed(1)
    x = {"frames": torch.randint(0, 256, (3, L, 16, 16, 3), generator=g, dtype=torch.uint8),
         "action": torch.randint(0, 5, (3, L), generator=g)}
    return model, model.prepare_inputs(x)


def _baseline(name):
    """A baseline (models.dreamer, models.nwm, models.transformer) on the raw cart-pole inputs
    of `_raw`."""
    def make():
        _, x = _raw()
        torch.manual_seed(0)
        return build_model(tiny_config(name), cartpole_spec()).eval(), x
    return make


MODELS = {"l2world-raw": _raw, "l2world-image": _image, "dreamer": _baseline("dreamer"),
          "nwm": _baseline("nwm"), "transformer": _baseline("transformer")}


def test_every_registered_model_is_covered():
    assert set(model_names()) == set(MODELS)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_forked_rollouts_equal_a_naive_rerun_of_every_prefix(name):
    model, x = MODELS[name]()
    stream, forked = stream_rollouts(model, x, CONTEXTS, HORIZONS)
    naive = naive_rollouts(model, x, CONTEXTS, HORIZONS)
    assert set(forked) == set(naive) == set(stream)
    for m in forked:
        np.testing.assert_allclose(forked[m], naive[m], rtol=1e-5, atol=1e-6, err_msg=m)
    # T + k > L is NaN (T = 100 entirely; T = 17 at k = 3 is the last that fits), else finite
    for c, T in enumerate(CONTEXTS):
        for i, k in enumerate(HORIZONS):
            assert np.isnan(forked[next(iter(forked))][:, c, i]).all() == (T + k > L), (T, k)
    # forking never touches the stream: the same as a stream without forks
    plain, _ = stream_rollouts(model, x)
    for m in stream:
        np.testing.assert_array_equal(stream[m], plain[m])
    if name == "l2world-image":
        assert {"psnr", "ssim", "pixel_mse", "latent_mse", "psnr_copy_last"} <= set(forked)
        # the copy-last reference of horizon k copies o_T, the last observed frame
        ref = naive_rollouts(model, x, (4,), (5,))["psnr_copy_last"][:, 0, 0]
        f = x["frames"].float() / 255
        want = -10 * torch.log10(((f[:, 3] - f[:, 8]) ** 2).flatten(1).mean(1))
        np.testing.assert_allclose(ref, want.numpy(), rtol=1e-5)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_a_k_step_prediction_reads_no_observation_after_o_T(name):
    """Replacing o_{T+1..T+k-1} (what a rollout must not read) leaves the error of o_{T+k}."""
    model, x = MODELS[name]()
    T, k = 9, 5
    _, before = stream_rollouts(model, x, (T,), (k,))
    g = torch.Generator().manual_seed(7)
    y = dict(x)
    for key, v in x.items():
        if v.is_floating_point() or v.dtype == torch.uint8:
            v = v.clone()
            span = v[:, T:T + k - 1]
            v[:, T:T + k - 1] = (torch.rand(span.shape, generator=g) * 200).to(v.dtype)
            y[key] = v
    _, after = stream_rollouts(model, y, (T,), (k,))
    for m in before:
        np.testing.assert_array_equal(before[m], after[m], err_msg=m)
    m = next(iter(before))  # the replacement matters: the target o_{T+2} is one of them
    assert not np.allclose(stream_rollouts(model, y, (T,), (2,))[1][m],
                           stream_rollouts(model, x, (T,), (2,))[1][m])


def test_k_step_targets_across_an_episode_end_are_masked():
    model, x = _raw()
    stream, forked = stream_rollouts(model, x, CONTEXTS, HORIZONS)
    masked = mask_invalid(forked, stream, CONTEXTS, HORIZONS)["mse"]
    term = x["terminated"].numpy()
    for c, T in enumerate(CONTEXTS):
        for i, k in enumerate(HORIZONS):
            if T + k > L:
                continue
            # steps T..T+k-1 (1-based) lead to o_{T+k}: an end among them voids the target
            crossed = term[:, T - 1:T + k - 1].any(1)
            assert np.array_equal(np.isnan(masked[:, c, i]), crossed), (T, k)
    assert np.isnan(masked).sum() > np.isnan(forked["mse"]).sum()


def test_a_model_without_as_input_is_refused_for_k_above_1():
    model, x = _raw()
    model.as_input = lambda pred, x_true: WorldModel.as_input(model, pred, x_true)
    stream_rollouts(model, x, CONTEXTS, (1,))  # one-step needs no feedback
    with pytest.raises(ModelError, match="--horizons 1"):
        stream_rollouts(model, x, CONTEXTS, (1, 2))


@pytest.mark.parametrize("bad, match", [({"contexts": (0, 10)}, "contexts"),
                                        ({"horizons": ()}, "horizons"),
                                        ({"horizons": (-1, 2)}, "horizons"),
                                        ({"batch_size": 0}, "batch_size")])
def test_bad_settings_are_refused(bad, match):
    with pytest.raises(EvalError, match=match):
        EvalConfig(**bad)
    assert EvalConfig(contexts=(10, 1, 10)).contexts == (1, 10)
