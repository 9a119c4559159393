"""SSIM (Wang et al. 2004) per frame, in torch: the image models' ``errors`` report it per
predicted frame. Defined as scikit-image's ``structural_similarity(a, b, data_range=1,
channel_axis=-1, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)``: an 11-tap
Gaussian window (sigma 1.5, truncated at 3.5 sigma), K1 = 0.01, K2 = 0.03, the SSIM map
averaged over the pixels whose window lies inside the image (scikit-image filters the whole
image and crops (win - 1) / 2 pixels per border, which is the same) and over channels.
``tests/eval/test_metrics.py`` checks it against scikit-image.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

SIGMA, TRUNCATE, K1, K2 = 1.5, 3.5, 0.01, 0.03


def gaussian_window(sigma: float = SIGMA, truncate: float = TRUNCATE) -> torch.Tensor:
    """The normalised 1-D Gaussian of scipy.ndimage (radius int(truncate * sigma + 0.5))."""
    r = int(truncate * sigma + 0.5)
    x = torch.arange(-r, r + 1, dtype=torch.float64)
    w = torch.exp(-0.5 * (x / sigma) ** 2)
    return w / w.sum()


def _filter(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Separable 'valid' Gaussian filter of x [N, C, H, W] -> [N, C, H - 2r, W - 2r]."""
    c = x.shape[1]
    x = F.conv2d(x, w.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)
    return F.conv2d(x, w.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)


def ssim(a: torch.Tensor, b: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Mean SSIM per frame: images a, b [N, C, H, W] (H, W >= 11) -> [N]."""
    a, b = a.float(), b.float()
    w = gaussian_window().to(a.device, a.dtype)
    if min(a.shape[-2:]) < len(w):
        raise ValueError(f"ssim needs images of at least {len(w)}x{len(w)}, got {list(a.shape)}")
    mu_a, mu_b = _filter(a, w), _filter(b, w)
    # variances as E[x^2] - E[x]^2 of the window (use_sample_covariance=False)
    var_a = _filter(a * a, w) - mu_a ** 2
    var_b = _filter(b * b, w) - mu_b ** 2
    cov = _filter(a * b, w) - mu_a * mu_b
    c1, c2 = (K1 * data_range) ** 2, (K2 * data_range) ** 2
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)
         / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2)))
    return s.flatten(1).mean(1)

