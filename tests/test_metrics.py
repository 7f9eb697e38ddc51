import math

import numpy as np
import pytest

from rtrf.metrics import MSE_FLOOR, mean_metrics, psnr, ssim


def _img(seed=0, h=32, w=40):
    return np.random.default_rng(seed).random((h, w, 3))


def test_psnr_known_value():
    gt = np.zeros((8, 8, 3))
    pred = np.full((8, 8, 3), 0.1)  # MSE 0.01 -> 20 dB
    assert psnr(pred, gt) == pytest.approx(20.0)


def test_psnr_identical_is_finite_100db():
    img = _img()
    value = psnr(img, img)
    assert math.isfinite(value)
    assert value == pytest.approx(-10 * math.log10(MSE_FLOOR)) == pytest.approx(100.0)  # float64 log10 of 1e-10


def test_psnr_is_per_image_then_mean():
    gt = [np.zeros((4, 4, 3)), np.zeros((4, 4, 3))]
    pred = [np.full((4, 4, 3), 0.1), np.full((4, 4, 3), 0.01)]  # 20 dB and 40 dB
    mean = mean_metrics([{"psnr": psnr(p, g)} for p, g in zip(pred, gt)])
    assert mean["psnr"] == pytest.approx(30.0)  # float64 log10 of exact powers of ten: rel 1e-6 (default) is loose
    assert mean["n_views"] == 2
    pooled = -10 * math.log10(np.mean([np.mean((p - g) ** 2) for p, g in zip(pred, gt)]))
    assert pooled < 23.1  # pooling the error is a different (lower) number: -10 log10(0.00505) = 22.97


def test_ssim_matches_skimage_options_and_bounds():
    from skimage.metrics import structural_similarity

    a, b = _img(0), np.clip(_img(0) + 0.05 * _img(1), 0, 1)
    ref = structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1
    )
    # the same float64 filters and formula as scikit-image: rel 1e-6 (default) is far above their rounding
    assert ssim(a, b) == pytest.approx(ref)
    assert ssim(a, a) == pytest.approx(1.0)
    assert ssim(a, _img(2)) < 0.2  # independent noise images: SSIM near 0


def test_torch_inputs_and_shape_checks():
    torch = pytest.importorskip("torch")
    a = _img()
    # same float64 values
    assert psnr(torch.from_numpy(a), torch.from_numpy(a * 0.9)) == pytest.approx(psnr(a, a * 0.9))
    with pytest.raises(ValueError):
        psnr(a, a[:-1])
    with pytest.raises(ValueError):
        psnr((a * 255).astype(np.uint8), a)


def test_mean_metrics_skips_non_numeric():
    out = mean_metrics([{"psnr": 10.0, "ssim": 0.5, "name": "a"}, {"psnr": 20.0, "ssim": 0.7, "name": "b"}])
    assert out == pytest.approx({"psnr": 15.0, "ssim": 0.6, "n_views": 2})  # float64 means of two: rel 1e-6 loose
    assert mean_metrics([]) == {"n_views": 0}
