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
    ann = ref.sample(pooled, torch.tensor([[61.0, 66.0, 31.0]]))
    sobel = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0
    full = torch.nn.functional.conv2d(pooled, torch.stack([sobel, sobel.T])[:, None], padding=1)[0]
    col = ((ann.xy[0, 0] - 0.5) / 2).round().long()
    row = ((ann.xy[0, 1] - 0.5) / 2).round().long()
    np.testing.assert_allclose(ann.g[0, 0].numpy(), full[0, row, col].numpy(), atol=1e-6)
    np.testing.assert_allclose(ann.g[0, 1].numpy(), full[1, row, col].numpy(), atol=1e-6)
    np.testing.assert_allclose(ann.xyn[0, 0].numpy(), ((ann.xy[0, 0] - 63.5) / FOCAL_PX).numpy(), rtol=1e-6)
    # The planes the iterations read: offsets from the rays' origin, their squared length, g . (u, v), h - 1.
    uv = ann.uv1[0, :2]
    np.testing.assert_array_equal((ann.xy[0] - ann.origin[0][:, None]).numpy(), uv.numpy())
    np.testing.assert_allclose(ann.uu[0].numpy(), (uv * uv).sum(0).numpy(), rtol=1e-6)
    np.testing.assert_allclose(ann.gu[0].numpy(), (ann.g[0] * uv).sum(0).numpy(), rtol=1e-5, atol=1e-7)
    h = torch.sqrt(1.0 + (ann.xyn[0].double() ** 2).sum(0))
    np.testing.assert_allclose(ann.hm1[0].numpy(), (h - 1.0).numpy(), rtol=1e-5)
    # Raw DN with the normalisation's scale gives the same gradient (the Sobel kernels sum to zero: no black level).
    raw = ref.sample(pooled * 240.0 + 15.0, torch.tensor([[61.0, 66.0, 31.0]]), dn_scale=torch.tensor(1.0 / 240.0))
    np.testing.assert_allclose(raw.g.numpy(), ann.g.numpy(), atol=1e-6)
    inside = ann.inside
    assert inside.min() == 1.0  # the whole annulus lies inside this frame


def test_samples_outside_the_frame_get_no_gradient_and_no_weight():
    """A disk crossing the frame's left border: the rays' pixels beyond it are clamped to the border's 3 x 3 patch
    (where the lit disk has a strong gradient), so the mask must zero their gradient and their edge weight, while
    the limb inside the frame keeps its weights."""
    ref = LimbRefiner((SIZE_PX, SIZE_PX), INTRINSICS, (8.0, 2.5), 2)
    circle = torch.tensor([[12.0, 64.0, 30.0]])
    pooled = pooled_tensor(disk_image((12.0, 64.0), 30.0, 0.01))
    geo = ref.geometry(circle)
    ann = ref.sample(pooled, circle, geo)
    w, _ = ref.weights(ann, geo, 8.0, ref.noise_level(pooled))
    outside = ann.inside[0] == 0
    assert outside.any() and (~outside).any()
    assert torch.all(ann.g[0][:, outside] == 0) and torch.all(w[0, 0][outside] == 0)
    assert float(w[0, 0][~outside].max()) > 0.5  # relative to the strongest edge: the limb inside the frame counts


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
    """All-black and saturated 512 x 512 frames, and a noise-only sky (15 DN + 1.5 DN Gaussian noise), through the
    shipped model (onnxruntime): finite circles, and the backbone's circle and sigmas (no limb is found; within 1e-3
    relative: the fit's variance is capped at 1e8 px^2, against coarse variances of up to ~1e4 px^2 on such frames, a
    gain of 1e-4), never a confident answer. The previous default
    gave the noise frame sigmas of 0.2-0.4 px and shrank the blank frames' coarse sigmas by its calibration scale."""
    from marsopnav.model import load_predictor

    noise = 15 + 1.5 * np.random.default_rng(0).standard_normal((512, 512))
    frames = np.stack([np.zeros((512, 512)), np.full((512, 512), 255.0), noise]).astype(np.float32)
    out = load_predictor().predict(frames, coarse=True)
    assert all(np.isfinite(v).all() for v in out.values())
    for k in ("center_x_px", "center_y_px", "radius_px"):
        assert np.all(out[f"sigma_{k}"] > 3.0), out
        np.testing.assert_allclose(out[f"sigma_{k}"], out[f"coarse_sigma_{k}"], rtol=1e-3)
        np.testing.assert_allclose(out[k], out[f"coarse_{k}"], atol=1e-2)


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


def _limbless_frames() -> np.ndarray:
    """Normalised frames (black level subtracted, / 240 DN) without a limb: the reviewer's noise-only sky (1.5 DN
    Gaussian noise) and an in-shadow frame as Basilisk writes one (the sky exactly at the black level) with hot and
    dead pixels, two of them on the coarse circle's limb."""
    rng = np.random.default_rng(5)
    noise = 1.5 / 240 * rng.standard_normal((SIZE_PX, SIZE_PX))
    shadow = np.zeros((SIZE_PX, SIZE_PX))
    for x, y, dn in ((103, 64, 240), (63, 24, 240), (20, 100, -15), (90, 30, 240), (40, 70, 240)):
        shadow[y, x] = dn / 240
    return np.stack([noise, shadow])


def test_a_frame_without_a_limb_returns_the_coarse_circle_and_sigmas():
    """No limb, no evidence: the fit's inward gradients must clear the image's own noise (3 sigma of the Sobel
    derivative) and add up to a limb's worth of contrast before they count, so noise alone, or a hot pixel in the
    annulus, leaves the coarse circle and its sigmas (within 0.1 %: the fit's variance is capped, not infinite).
    With weights relative to the frame's strongest edge the noise frame's sigmas fell to ~0.3 px."""
    ref = LimbRefiner((SIZE_PX, SIZE_PX), INTRINSICS, (8.0, 4.0, 2.5), 2, noise_floor=1.0 / (2 * 240))
    pooled = torch.nn.functional.avg_pool2d(torch.from_numpy(_limbless_frames().astype(np.float32))[:, None], 2)
    coarse = torch.tensor([[63.0, 64.0, 40.0], [63.0, 64.0, 40.0]])
    lv = torch.log(torch.full((2, 3), 25.0))
    mean, cov, _, _ = ref(pooled, coarse, lv)
    sigma = torch.sqrt(torch.diagonal(cov, dim1=1, dim2=2)).numpy()
    assert np.all(sigma >= 5.0 * (1 - 1e-3)), sigma
    np.testing.assert_allclose(mean.numpy(), coarse.numpy(), atol=0.01)
    # A lit limb in the same noise is still refined far below the coarse sigma.
    lit = pooled_tensor(disk_image((61.2, 65.7), 40.0, 1.5 / 240) * 0.3)
    mean, cov, _, _ = ref(lit, coarse[:1], lv[:1])
    assert torch.all(torch.sqrt(torch.diagonal(cov, dim1=1, dim2=2)) < 1.0)
    assert torch.all(torch.abs(mean - torch.tensor([[61.2, 65.7, 40.0]])) < 0.6)


def _tiny_refining_net():
    from marsopnav.model.config import model_config
    from marsopnav.model.network import MarsNet

    return MarsNet(model_config("marsnet-lite", (SIZE_PX, SIZE_PX), 15.0, 240.0, intrinsics_px=INTRINSICS)).eval()


def test_the_output_calibration_scales_the_fit_not_the_coarse_sigma():
    """The outputs' calibration scale multiplies the fit's covariance before it is combined (Joseph's form), so a
    frame whose fit carries nothing (a blank frame) returns exactly the backbone's sigma even when the scale is 0.3;
    a scale on the combined variance shrank it to 0.3 times."""
    net = _tiny_refining_net()
    net.set_refine_calibration(1.0, (0.0, 0.0, 0.0), [2 * math.log(0.3)] * 3, None, (0.01,) * 3, (0.0,) * 3)
    blank = torch.full((2, 1, SIZE_PX, SIZE_PX), 15.0)
    blank[1] = 255.0
    with torch.no_grad():
        mean, lv, coarse, coarse_lv = net(blank)
    np.testing.assert_allclose(lv.exp().sqrt().numpy(), coarse_lv.exp().sqrt().numpy(), rtol=1e-4)


def test_one_gate_width_per_refinement_iteration():
    """refine_bands_px (8, 4, 2.5) with refine_iterations = 2 used to drop the last (narrowest) gate silently."""
    from marsopnav.model.config import model_config
    from marsopnav.model.errors import ModelConfigError

    with pytest.raises(ModelConfigError, match="refine_bands_px.*refine_iterations = 2"):
        model_config("marsnet-lite", (SIZE_PX, SIZE_PX), intrinsics_px=INTRINSICS, refine_iterations=2)
    cfg = model_config(
        "marsnet-lite", (SIZE_PX, SIZE_PX), intrinsics_px=INTRINSICS, refine_bands_px=(8.0, 2.5), refine_iterations=2
    )
    assert cfg.bands_px == (8.0, 2.5)


def test_the_benchmark_rows_take_a_set_without_low_phase_frames():
    """bench/marsnet.py's table row of an all-crescent set (no frame at phase <= 150 deg) has no low-phase RMSE
    instead of a KeyError."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "marsnet.py"
    spec = importlib.util.spec_from_file_location("bench_marsnet", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    truth = np.array([[100.0, 100.0, 50.0], [200.0, 150.0, 60.0]])
    keys = ("center_x_px", "center_y_px", "radius_px")
    pred = {k: truth[:, i] + 0.5 for i, k in enumerate(keys)} | {f"sigma_{k}": np.ones(2) for k in keys}
    row = bench.accuracy_row("x", bench.accuracy(pred, truth, np.array([160.0, 170.0])))
    assert "rmse_phase<=150" not in row and row["rmse_phase>150"] == "0.50 / 0.50 / 0.50"
