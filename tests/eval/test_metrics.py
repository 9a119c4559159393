"""Per-frame image metrics against scikit-image, and the one statistics module."""

import numpy as np
import pytest
import torch
from scipy import stats as sps

from l2world.eval.stats import env_mean_ci, log_bins, mean_ci
from l2world.models.ssim import ssim

skimage_metrics = pytest.importorskip("skimage.metrics")  # the `test` extra installs it


def _reference(a, b):
    return [skimage_metrics.structural_similarity(
        x, y, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1,
        channel_axis=-1) for x, y in zip(a, b)]


@pytest.mark.parametrize("shape", [(4, 32, 32, 3), (3, 17, 23, 3), (2, 11, 11, 1)])
def test_ssim_equals_scikit_image(shape):
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:shape[1], 0:shape[2]] / 10
    smooth = (np.sin(yy + xx)[None, ..., None] + 1) / 2 * rng.uniform(0.3, 1, (shape[0], 1, 1,
                                                                            shape[3]))
    a = np.clip(smooth + 0.05 * rng.standard_normal(shape), 0, 1)
    b = np.clip(a + rng.uniform(0.01, 0.3, (shape[0], 1, 1, 1)) * rng.standard_normal(shape),
                0, 1)
    ours = ssim(torch.tensor(a).permute(0, 3, 1, 2), torch.tensor(b).permute(0, 3, 1, 2))
    np.testing.assert_allclose(ours.numpy(), _reference(a, b), rtol=1e-5, atol=1e-6)
    same = ssim(torch.tensor(a).permute(0, 3, 1, 2), torch.tensor(a).permute(0, 3, 1, 2))
    np.testing.assert_allclose(same.numpy(), 1.0, atol=1e-6)


def test_ssim_refuses_images_smaller_than_its_window():
    with pytest.raises(ValueError, match="11x11"):
        ssim(torch.zeros(1, 3, 10, 32), torch.zeros(1, 3, 10, 32))


def test_mean_ci_is_the_t_interval():
    x = np.array([1.0, 2.0, 4.0, 7.0])
    mu, half = mean_ci(x)
    lo, hi = sps.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=sps.sem(x))
    assert mu == pytest.approx(3.5) and half == pytest.approx((hi - lo) / 2)
    assert mean_ci(np.array([5.0, np.nan])) == (5.0, 0.0)
    assert np.isnan(mean_ci(np.array([]))[0])


def test_env_means_first_then_over_envs():
    env = np.array(["a", "a", "a", "b"])
    mean, half, n = env_mean_ci(env, np.array([1.0, 2.0, 3.0, 10.0]))
    assert (mean, n) == (6.0, 2)  # mean of env means (2, 10), not of rows (4)
    assert half == pytest.approx(sps.t.ppf(0.975, 1) * np.std([2, 10], ddof=1) / np.sqrt(2))


def test_log_bins_cover_1_to_t_max():
    for t_max in (1, 7, 199, 10000):
        e = log_bins(t_max)
        assert e[0] == 1 and e[-1] == t_max + 1 and np.all(np.diff(e) > 0)
