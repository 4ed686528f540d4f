"""MarsNet: the paper's convolutional network for the CAD circle of Mars, with a log-variance per output.

Architecture (Teil, Bateman and Schaub, "MarsNet Architecture" and its Figure 1; REFERENCE section 1), as a
function of the constructor arguments:

    raw DN (B, 1, H, W)
      -> fixed input normalisation  x = (DN - black_offset_dn) / scale_dn      (constants from the training shards)
      -> fixed average pooling by ``downsample`` (1 for the paper's full-resolution net)
      -> for each width c in ``widths``: a strided 3 x 3 down-convolution (stride 2) -> LeakyReLU -> BatchNorm,
         then ``blocks_per_stage`` ResNet blocks (one number for all stages, or one per stage), each twice
         (3 x 3 conv -> LeakyReLU -> BatchNorm -> Dropout) plus the identity skip
      -> flatten -> one linear layer -> 6 numbers: the coarse circle and its log-variances
      -> (``refine_iterations`` > 0) the limb refinement on the 2 x 2-pooled raw DN of the full-resolution image
         (:mod:`marsopnav.model.refine`: a gradient-weighted horizon fit, fixed arithmetic, no weights)

The head's six numbers are decoded to full-resolution pixels, in the project's pixel convention (pixel (i, j) is
column i, row j; its centre at x = i, y = j; see :mod:`marsopnav.scenes.frames`):

    center_x_px = (W - 1) / 2 + (W / 2) u0        center_y_px = (H - 1) / 2 + (H / 2) u1
    radius_px   = (min(W, H) / 2) u2              log sigma^2 (px^2) = v_k + 2 ln(scale_k) + calibration_k

so the net works in a unit range whatever the image size. ``calibration_k`` is the per-output log-variance
offset fitted after training on the validation split (:mod:`marsopnav.model.calibration`); it is part of the
exported graph. The input must be ``(B, 1, H, W)`` with H and W the sizes the model was built for, both divisible by
``downsample * 2 ** len(widths)`` (the total stride); non-square sizes work.

The flattening head keeps where each feature lies (a global pooling would throw away the position the net
regresses); it reads the features scaled by 1 / sqrt(their count), so Adam's first steps cannot throw the outputs
far off whatever the input size (see ``__init__``). Dropout is identity at inference (PyTorch rescales during training
instead, the same expectation as the
paper's "weight each neuron output by half").

With the refinement, :meth:`MarsNet.forward` returns the refined circle and its calibrated log-variances, then the
coarse ones (four tensors); without it, the coarse two. Training fits the backbone alone
(:meth:`forward_prepared`); the refinement's error model is calibrated afterwards on the validation split.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from .config import MarsNetConfig
from .refine import diag3, diag_embed3

#: Block size (px) over which the black level is averaged before its minimum is taken (``estimate_black``).
BLACK_BLOCK_PX = 16


def _conv_unit(c_in: int, c_out: int, stride: int, slope: float, dropout: float) -> list[nn.Module]:
    layers = [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.LeakyReLU(slope), nn.BatchNorm2d(c_out)]
    if dropout > 0:
        layers.append(nn.Dropout(dropout))
    return layers


class ResBlock(nn.Module):
    """Twice (3 x 3 conv -> LeakyReLU -> BatchNorm -> Dropout), plus the identity: ``(B, C, h, w) -> same``."""

    def __init__(self, channels: int, slope: float, dropout: float):
        super().__init__()
        self.body = nn.Sequential(
            *_conv_unit(channels, channels, 1, slope, dropout), *_conv_unit(channels, channels, 1, slope, dropout)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class MarsNet(nn.Module):
    """Raw DN ``(B, 1, H, W)`` -> (mean ``(B, 3)`` px, log-variance ``(B, 3)`` px^2), outputs in
    :data:`marsopnav.model.config.OUTPUTS` order.

    See the module docstring for the layers and the decoding. :meth:`prepare` (normalisation and pooling, no
    weights) and :meth:`forward_prepared` split :meth:`forward` so training can cache prepared images.
    """

    def __init__(self, config: MarsNetConfig):
        super().__init__()
        self.config = config.validate()
        h, w = config.input_shape_px
        self.register_buffer("black_offset_dn", torch.tensor(float(config.black_offset_dn)))
        self.register_buffer("inv_scale", torch.tensor(1.0 / float(config.scale_dn)))
        layers: list[nn.Module] = []
        c_in = 1
        for c, blocks in zip(config.widths, config.stage_blocks):
            layers += _conv_unit(c_in, c, 2, config.leaky_slope, 0.0)
            layers += [ResBlock(c, config.leaky_slope, config.dropout) for _ in range(blocks)]
            c_in = c
        self.features = nn.Sequential(*layers)
        s = config.total_stride
        n_features = c_in * (h // s) * (w // s)
        self.head = nn.Linear(n_features, 6)
        # The head reads the features scaled by 1 / sqrt(n): an Adam step moves every weight by about the learning
        # rate, so with the raw sum of n features the output would jump by up to ~ lr x n per step (at n = 8192 and
        # lr = 1e-3, some 1700 px at 512 px: the first epoch diverged to a 466 px RMSE); 1 / sqrt(n) bounds it to
        # ~ lr x sqrt(n) and learned faster than 1 / n in a trial on 160 Table 6 frames.
        self.register_buffer("head_input_scale", torch.tensor(n_features**-0.5))
        nn.init.zeros_(self.head.bias)
        nn.init.zeros_(self.head.weight)
        with torch.no_grad():
            self.head.bias[2] = 0.5  # start at a radius of a quarter of the frame, not zero
        self.register_buffer("offset_px", torch.tensor([(w - 1) / 2.0, (h - 1) / 2.0, 0.0]))
        scale = torch.tensor([w / 2.0, h / 2.0, min(w, h) / 2.0])
        self.register_buffer("scale_px", scale)
        self.register_buffer(
            "log_var_offset", 2.0 * torch.log(scale) + torch.tensor([float(v) for v in config.calibration_log_var])
        )
        self.refiner = None
        if config.refine_iterations:
            from .refine import NOISE_FLOOR_DN, LimbRefiner

            p = config.refine_pool
            floor = NOISE_FLOOR_DN / (p * config.scale_dn)  # 1 DN of white raw noise, pooled by p, normalised
            self.refiner = LimbRefiner(config.input_shape_px, config.intrinsics_px, config.bands_px, p, floor)
            # The outputs' calibration (non-persistent: a checkpoint carries it in its config), set just below.
            for name in (
                "refine_log_var_offset",
                "refine_output_floor",
                "refine_output_arc",
                "refine_output_arc_power",
            ):
                self.register_buffer(name, torch.zeros(3), persistent=False)
            self.set_refine_calibration(
                config.refine_noise_scale, config.refine_floor_px2, config.refine_calibration_log_var, None
            )

    def prepare(self, raw_dn: torch.Tensor) -> torch.Tensor:
        """The fixed, weight-free input stage: ``(B, 1, H, W)`` DN -> ``(B, 1, H / d, W / d)`` normalised."""
        x = self.normalise(raw_dn)
        d = self.config.downsample
        return nn.functional.avg_pool2d(x, d) if d > 1 else x

    def forward_prepared(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Prepared input -> (mean px ``(B, 3)``, log-variance px^2 ``(B, 3)``)."""
        u = self.head(torch.flatten(self.features(x), 1) * self.head_input_scale)
        return self.offset_px + self.scale_px * u[:, :3], u[:, 3:] + self.log_var_offset

    def black_level(self, raw_dn: torch.Tensor, pooled_by: int = 1) -> torch.Tensor:
        """The black level DN, fixed or (``estimate_black``) each image's own ``(B, 1, 1, 1)``: the minimum of its
        means over 16 x 16-pixel blocks (:class:`marsopnav.model.config.MarsNetConfig`); ``raw_dn`` may come
        average-pooled by ``pooled_by`` (a divisor of 16: the blocks' means are the same)."""
        if not self.config.estimate_black:
            return self.black_offset_dn
        return nn.functional.avg_pool2d(raw_dn, BLACK_BLOCK_PX // pooled_by).amin((2, 3), keepdim=True)

    def normalise(self, raw_dn: torch.Tensor, black=None) -> torch.Tensor:
        """Raw DN -> (DN - black) / scale (``black``: :meth:`black_level` of ``raw_dn`` unless given)."""
        return (raw_dn - (self.black_level(raw_dn) if black is None else black)) * self.inv_scale

    def forward(self, raw_dn: torch.Tensor):
        if self.refiner is None:
            return self.forward_prepared(self.prepare(raw_dn))
        pooled, coarse, coarse_lv = self._coarse(raw_dn)
        mean, cov, _, _ = self.refiner(pooled, coarse, coarse_lv, self.calibrated_fit_covariance, self.inv_scale)
        var = torch.clamp(diag3(cov), min=1e-8)
        return mean, torch.log(var), coarse, coarse_lv

    def calibrated_fit_covariance(self, fit_cov: torch.Tensor, arc_cov: torch.Tensor) -> torch.Tensor:
        """The fit's covariance under the outputs' calibration, ``s^2 (S + diag(f_out + c v_arc^p))`` ``(B, 3, 3)``
        px^2 (``s^2 = exp(refine_calibration_log_var)``, ``v_arc`` the diagonal of the fit's arc covariance): what
        :meth:`LimbRefiner.combine` carries through the gain, so the calibration scales the fit's part of the
        refined covariance and never the coarse circle's."""
        arc = torch.pow(diag3(arc_cov), self.refine_output_arc_power)
        extra = diag_embed3(self.refine_output_floor + self.refine_output_arc * arc)
        s = torch.exp(0.5 * self.refine_log_var_offset)
        return (fit_cov + extra) * (s[:, None] * s[None, :])

    def refine_evidence(self, raw_dn: torch.Tensor):
        """For calibrating the refinement: (coarse mean clamped as the refinement takes it, coarse log-variance, the
        fit's circle before the bias correction, its statistical covariance before the error model ``(B, 3, 3)``, its
        arc covariance, the arc's centroid ``(B, 2)``)."""
        pooled, coarse, coarse_lv = self._coarse(raw_dn)
        coarse = self.refiner.plausible(coarse)
        fit, stat, arc_cov, arc = self.refiner.arc_evidence(pooled, coarse, self.inv_scale)
        cap = self.refiner.fit_covariance
        return coarse, coarse_lv, fit, cap(stat, calibrated=False), cap(arc_cov, calibrated=False), arc

    def _coarse(self, raw_dn: torch.Tensor):
        """Pooling commutes with the affine normalisation, so the image is pooled first, by the refinement's
        factor, then on to the backbone's when it divides it, and normalised there: (the image pooled by the
        refinement's factor, in raw DN: the refinement's gradient and noise level need no black level and take the
        normalisation's scale on their few samples, :meth:`LimbRefiner.sample`; coarse mean, coarse log-variance)."""
        p, d = self.refiner.pool, self.config.downsample
        pooled_dn = nn.functional.avg_pool2d(raw_dn, p) if p > 1 else raw_dn
        if d % p == 0:
            black = self.black_level(pooled_dn, p) if BLACK_BLOCK_PX % p == 0 else self.black_level(raw_dn)
            x = self.normalise(nn.functional.avg_pool2d(pooled_dn, d // p) if d > p else pooled_dn, black)
        else:
            x = self.prepare(raw_dn)
        coarse, coarse_lv = self.forward_prepared(x)
        return pooled_dn, coarse, coarse_lv

    def set_refine_calibration(
        self,
        noise_scale: float,
        floor_px2,
        calibration_log_var,
        bias=None,
        output_floor_px2=None,
        output_arc=None,
        output_arc_power=None,
    ) -> None:
        """The refinement's error model, its outputs' calibration (log-variance offsets, ``output_floor_px2``, the
        arc term's coefficient and power) and (``bias``, ``(9, 3)`` px) its learned bias correction (see the
        config); None keeps the config's."""
        cal = tuple(float(v) for v in calibration_log_var)
        floor = tuple(float(v) for v in floor_px2)
        out_floor = tuple(
            float(v) for v in (self.config.refine_output_floor_px2 if output_floor_px2 is None else output_floor_px2)
        )
        out_arc = tuple(float(v) for v in (self.config.refine_output_arc_px2 if output_arc is None else output_arc))
        power = self.config.refine_output_arc_power if output_arc_power is None else output_arc_power
        power = tuple(float(v) for v in power)
        bias = self.config.refine_bias_px if bias is None else tuple(tuple(float(v) for v in row) for row in bias)
        self.config = dataclasses.replace(
            self.config,
            refine_noise_scale=float(noise_scale),
            refine_floor_px2=floor,
            refine_calibration_log_var=cal,
            refine_bias_px=bias,
            refine_output_floor_px2=out_floor,
            refine_output_arc_px2=out_arc,
            refine_output_arc_power=power,
        )
        with torch.no_grad():
            if bias:
                self.refiner.bias_coefficients.copy_(torch.tensor(bias))
            self.refiner.fit_noise_scale.fill_(float(noise_scale))
            self.refiner.fit_floor_px2.copy_(torch.tensor(floor))
            self.refine_log_var_offset.copy_(torch.tensor(cal))
            self.refine_output_floor.copy_(torch.tensor(out_floor))
            self.refine_output_arc.copy_(torch.tensor(out_arc))
            self.refine_output_arc_power.copy_(torch.tensor(power))

    def set_calibration(self, calibration_log_var) -> None:
        """Replace the calibration offsets (natural log of the variance scale per output)."""
        cal = tuple(float(v) for v in calibration_log_var)
        self.config = dataclasses.replace(self.config, calibration_log_var=cal)
        with torch.no_grad():
            self.log_var_offset.copy_(2.0 * torch.log(self.scale_px) + torch.tensor(cal))


def _stage_starts(config: MarsNetConfig) -> list[int]:
    """Index in ``MarsNet.features`` of each stage's down-convolution (3 modules: conv, LeakyReLU, BatchNorm; then
    one module per ResNet block)."""
    starts, i = [], 0
    for blocks in config.stage_blocks:
        starts.append(i)
        i += 3 + blocks
    return starts


def prunable(source: MarsNetConfig, target: MarsNetConfig) -> bool:
    """Whether ``target`` is ``source`` with fewer (or as many) ResNet blocks in some stages and nothing else changed
    in the weights' shapes (:func:`prune_state_dict` maps the weights)."""
    a, b = source.architecture(), target.architecture()
    same = all(a[k] == b[k] for k in a if k != "blocks_per_stage")
    return same and all(n <= m for n, m in zip(target.stage_blocks, source.stage_blocks))


def prune_state_dict(state: dict, source: MarsNetConfig, target: MarsNetConfig) -> dict:
    """A trained net's weights (``state``, of ``source``) for a net of ``target`` with fewer ResNet blocks per stage
    (:func:`prunable`): each stage keeps its down-convolution and its first blocks, the head and the buffers stay.
    Residual blocks are close to the identity, so a net without some of them starts near the trained one (Veit,
    Wilber and Belongie 2016, "Residual networks behave like ensembles of relatively shallow networks"), for a
    fine-tune."""
    if not prunable(source, target):
        raise ValueError(f"cannot prune {source.architecture()} to {target.architecture()}")
    index = {}
    for s_src, s_dst, n in zip(_stage_starts(source), _stage_starts(target), target.stage_blocks):
        for k in range(3 + n):
            index[s_src + k] = s_dst + k
    out = {}
    for key, value in state.items():
        if not key.startswith("features."):
            out[key] = value
            continue
        _, i, rest = key.split(".", 2)
        if int(i) in index:
            out[f"features.{index[int(i)]}.{rest}"] = value
    return out


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


#: Keys that only a training checkpoint (``checkpoints/last.pt``, ``best.pt``) holds; a run's final ``model.pt``
#: (weights after the sigma and refinement calibration) has only ``config`` and ``model``.
TRAINING_ONLY_KEYS = ("optimizer", "scheduler", "epoch", "metrics", "best", "identity", "split")


def read_checkpoint(path) -> dict:
    """The dict a ``marsopnav train`` checkpoint holds (``config``, ``model``, and for a training checkpoint the
    optimizer state etc.). :class:`marsopnav.model.errors.CheckpointError` (exit 2) naming the file when it is
    missing, not a torch file, or not a dict with ``config`` and ``model``."""
    from pathlib import Path

    from .errors import CheckpointError

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # pickle, zip and torch errors of a file that is not a checkpoint
        raise CheckpointError(f"{path}: not a marsopnav checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or not {"config", "model"} <= set(state):
        got = f"a dict with keys {sorted(map(str, state))}" if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{path}: not a marsopnav checkpoint (expected a dict with config and model, got {got})")
    return state


def is_training_checkpoint(state: dict) -> bool:
    """Whether a checkpoint dict is a training one (saved before the calibration) rather than a final ``model.pt``."""
    return any(k in state for k in TRAINING_ONLY_KEYS)


def load_marsnet(path, final: bool = False) -> MarsNet:
    """The MarsNet of a checkpoint file, in eval mode. ``final``: refuse a training checkpoint (its config was saved
    before the calibration, so its sigmas and its refinement's error model are not fitted) with
    :class:`marsopnav.model.errors.CheckpointError` pointing to the run's ``model.pt``. Every failure to load
    (missing file, not a checkpoint, a config or weights that do not fit) is that error, naming the file."""
    from pathlib import Path

    from .errors import CheckpointError

    path = Path(path)
    state = read_checkpoint(path)
    if final and is_training_checkpoint(state):
        run_dir = path.parent.parent if path.parent.name == "checkpoints" else path.parent
        raise CheckpointError(
            f"{path}: a training checkpoint (epoch {state.get('epoch', '?')}, saved before the sigma and refinement "
            f"calibration), not a calibrated final model; export the run's model.pt ({run_dir / 'model.pt'})"
        )
    try:
        model = MarsNet(MarsNetConfig.from_json(state["config"]))
        model.load_state_dict(state["model"])
    except Exception as exc:  # a config or state dict that does not rebuild this network
        raise CheckpointError(f"{path}: not a loadable MarsNet checkpoint ({type(exc).__name__}: {exc})") from None
    return model.eval()
