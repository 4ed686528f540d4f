"""MarsNet's limb refinement and its calibration: the picked gradient, honest sigmas on small disks, garbage input,
the bias frames and the out-of-sample grading of the validation split.

Synthetic disks drawn in the test (a blurred, noisy step at a known radius); no render, so these run in seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from marsopnav.model import refine
from marsopnav.model.calibration import (
    coverage,
    cross_fitted_outputs,
    episode_halves,
    fit_refinement_error_model,
    refined_outputs,
)
from marsopnav.model.refine import LimbRefiner
from marsopnav.model.train import bias_frames

SIZE_PX = 128
#: The default camera: 55 deg across 128 px.
FOCAL_PX = 64 / math.tan(math.radians(27.5))
INTRINSICS = (FOCAL_PX, FOCAL_PX, 63.5, 63.5)


def disk_image(centre_px, radius_px, noise: float, seed: int = 0) -> np.ndarray:
    """A lit disk of brightness 1 with a 1.5 px wide edge on a dark sky, plus Gaussian noise: ``(SIZE_PX, SIZE_PX)``."""
    yy, xx = np.mgrid[0:SIZE_PX, 0:SIZE_PX].astype(np.float64)
    d = np.hypot(xx - centre_px[0], yy - centre_px[1]) - radius_px
    image = 1.0 / (1.0 + np.exp(d / 1.5))
    return image + noise * np.random.default_rng(seed).standard_normal(image.shape)


def pooled_tensor(image: np.ndarray) -> torch.Tensor:
    return torch.nn.functional.avg_pool2d(torch.from_numpy(image.astype(np.float32))[None, None], 2)


def test_the_gradient_at_the_picked_pixels_is_the_sobel_of_the_pooled_image():
    """The refinement gathers each picked pixel's 3 x 3 neighbourhood instead of convolving the whole image; the
    result must be the Sobel convolution's value at that pixel, and the pixel's coordinates its pooled centre
    (x = 2 i + 0.5 at pool 2) with x' = (x - c_x) / f_x."""
    ref = LimbRefiner((SIZE_PX, SIZE_PX), INTRINSICS, (8.0, 2.5), 2)
    pooled = pooled_tensor(disk_image((60.3, 66.8), 30.0, 0.05))
    table, g, inside = ref.sample(pooled, torch.tensor([[61.0, 66.0, 31.0]]))
    sobel = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0
    full = torch.nn.functional.conv2d(pooled, torch.stack([sobel, sobel.T])[:, None], padding=1)[0]
    col = ((table[0] - 0.5) / 2).round().long()[0]
    row = ((table[1] - 0.5) / 2).round().long()[0]
    np.testing.assert_allclose(g[0][0].numpy(), full[0, row, col].numpy(), atol=1e-6)
    np.testing.assert_allclose(g[1][0].numpy(), full[1, row, col].numpy(), atol=1e-6)
    np.testing.assert_allclose(table[2][0].numpy(), ((table[0][0] - 63.5) / FOCAL_PX).numpy(), rtol=1e-6)
    assert inside.min() == 1.0  # the whole annulus lies inside this frame


@pytest.mark.parametrize("radius_px", [20.0, 45.0])
def test_a_small_disk_gets_no_smaller_sigma_from_sampling_its_pixels_twice(monkeypatch, radius_px):
    """On a disk whose limb is shorter than the number of rays (here 2 pi r / 2 < 256 pooled pixels), neighbouring
    rays pick the same pixels. Quadrupling the rays then picks each pixel four times as often but adds no
    information, so the fit's statistical variance must stay (within 30 %: the gate's weights move a little with
    the finer sampling); counted as independent pixels it fell by about 4x."""
    image = disk_image((61.2, 65.7), radius_px, 0.05)
    coarse = torch.tensor([[62.0, 65.0, radius_px + 1.0]])
    variances = []
    for rays in (256, 1024):
        monkeypatch.setattr(refine, "RAYS", rays)
        ref = LimbRefiner((SIZE_PX, SIZE_PX), INTRINSICS, (8.0, 2.5), 2)
        fit, stat, _, _ = ref.arc_evidence(pooled_tensor(image), coarse)
        # On the limb (a curved, blurred edge of a small disk reads a few tenths of a pixel off; the learned bias
        # correction takes that out in a trained model).
        assert np.all(np.abs((fit - torch.tensor([[61.2, 65.7, radius_px]]))[0].numpy()) < 0.6)
        variances.append(torch.diagonal(stat, dim1=1, dim2=2)[0].numpy())
    ratio = variances[1] / variances[0]
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio


def test_garbage_coarse_circles_and_blank_frames_give_finite_outputs_and_large_sigmas():
    """A coarse circle far outside the frame, a negative or a huge radius (what a backbone may say about a frame it
    cannot read) is clamped before the fit: the outputs stay finite. A blank (all-black or saturated: after the
    black level both are zero) frame has no limb, so the refined circle is the coarse one with its sigmas."""
    ref = LimbRefiner((SIZE_PX, SIZE_PX), INTRINSICS, (8.0, 2.5), 2)
    pooled = pooled_tensor(disk_image((61.2, 65.7), 30.0, 0.05))
    bad = torch.tensor([[1e6, -1e6, 1e7], [63.5, 63.5, -50.0], [63.5, 63.5, 0.0], [-3e4, 63.5, 900.0]])
    lv = torch.log(torch.full((4, 3), 25.0))
    mean, cov, fit, arc = ref(pooled.expand(4, -1, -1, -1), bad, lv)
    for t in (mean, cov, fit, arc):
        assert torch.isfinite(t).all()
    clamped = ref.plausible(bad)
    assert torch.all(clamped[:, 2] >= 4.0) and torch.all(clamped[:, 2] <= SIZE_PX)
    assert torch.all(clamped[:, :2].abs() <= 2 * SIZE_PX)
    blank = torch.zeros_like(pooled).expand(2, -1, -1, -1)
    mean, cov, _, _ = ref(blank, bad[:2], lv[:2])
    sigma = torch.sqrt(torch.diagonal(cov, dim1=1, dim2=2))
    np.testing.assert_allclose(sigma.numpy(), 5.0, rtol=1e-3)  # the coarse sigma: the fit adds nothing
    np.testing.assert_allclose(mean.numpy(), ref.plausible(bad[:2]).numpy(), atol=1e-3)


def test_the_shipped_model_on_blank_frames_is_finite_and_unsure():
    """All-black and saturated 512 x 512 frames through the shipped model (onnxruntime): finite circles, sigmas of
    several pixels (the backbone's own, since no limb is found), never a confident answer."""
    from marsopnav.model import load_predictor

    frames = np.stack([np.zeros((512, 512), np.uint8), np.full((512, 512), 255, np.uint8)])
    out = load_predictor().predict(frames)
    assert all(np.isfinite(v).all() for v in out.values())
    for k in ("sigma_center_x_px", "sigma_center_y_px", "sigma_radius_px"):
        assert np.all(out[k] > 3.0), out


def test_the_bias_frames_span_the_whole_training_list():
    """The bias correction's frames are spread evenly over all training frames (not the first 80 % of them)."""
    train = np.arange(10, 7534)
    idx = bias_frames(train)
    assert len(idx) == 2000 and idx[0] == train[0] and idx[-1] == train[-1]
    assert np.all(np.diff(idx) >= 3) and np.all(np.diff(idx) <= 4)
    np.testing.assert_array_equal(bias_frames(train[:50]), train[:50])


def test_the_validation_metrics_are_graded_out_of_sample():
    """Two halves of the validation episodes whose fits err by 1 px and by 3 px (the same claimed sigmas): a
    calibration fitted on both covers about 68 % of all frames, but each half graded with the error model fitted on
    the other half is over-covered (the 1 px half, sigmas sized for 3 px) or under-covered (the 3 px half). The
    halves hold whole episodes."""
    rng = np.random.default_rng(3)
    episodes = np.repeat(np.arange(40), 10)
    halves = episode_halves(np.stack([np.zeros_like(episodes), episodes], 1))
    assert set(np.unique(halves)) == {0, 1} and all(len(np.unique(halves[episodes == k])) == 1 for k in range(40))
    n = len(episodes)
    truth = rng.uniform(100, 200, (n, 3))
    scale = np.where(halves == 0, 1.0, 3.0)[:, None]
    fit = truth + scale * rng.standard_normal((n, 3))
    coarse = truth + 10.0 * rng.standard_normal((n, 3))
    args = (coarse, np.full((n, 3), 100.0), fit, np.eye(3)[None].repeat(n, 0) * 0.01, np.full((n, 3), 0.01))
    mean, lv = cross_fitted_outputs(truth, *args, halves)
    z = (mean - truth) / np.exp(0.5 * lv)
    assert np.all(coverage(z[halves == 0], 1.0) > 0.9) and np.all(coverage(z[halves == 1], 1.0) < 0.5)
    mean, lv = refined_outputs(fit_refinement_error_model(truth, *args), *args)
    assert np.all(np.abs(coverage((mean - truth) / np.exp(0.5 * lv), 1.0) - 0.68) < 0.06)
