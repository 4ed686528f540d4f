"""MarsNet: the paper's convolutional network for the CAD circle of Mars, with a log-variance per output.

Architecture (Teil, Bateman and Schaub, "MarsNet Architecture" and its Figure 1; REFERENCE section 1), as a
function of the constructor arguments:

    raw DN (B, 1, H, W)
      -> fixed input normalisation  x = (DN - black_offset_dn) / scale_dn      (constants from the training shards)
      -> fixed average pooling by ``downsample`` (1 for the paper's full-resolution net)
      -> for each width c in ``widths``: a strided 3 x 3 down-convolution (stride 2) -> LeakyReLU -> BatchNorm,
         then ``blocks_per_stage`` ResNet blocks, each twice (3 x 3 conv -> LeakyReLU -> BatchNorm -> Dropout)
         plus the identity skip
      -> flatten -> one linear layer -> 6 numbers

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
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from .config import MarsNetConfig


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
        for c in config.widths:
            layers += _conv_unit(c_in, c, 2, config.leaky_slope, 0.0)
            layers += [ResBlock(c, config.leaky_slope, config.dropout) for _ in range(config.blocks_per_stage)]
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

    def prepare(self, raw_dn: torch.Tensor) -> torch.Tensor:
        """The fixed, weight-free input stage: ``(B, 1, H, W)`` DN -> ``(B, 1, H / d, W / d)`` normalised."""
        x = (raw_dn - self.black_offset_dn) * self.inv_scale
        d = self.config.downsample
        return nn.functional.avg_pool2d(x, d) if d > 1 else x

    def forward_prepared(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Prepared input -> (mean px ``(B, 3)``, log-variance px^2 ``(B, 3)``)."""
        u = self.head(torch.flatten(self.features(x), 1) * self.head_input_scale)
        return self.offset_px + self.scale_px * u[:, :3], u[:, 3:] + self.log_var_offset

    def forward(self, raw_dn: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_prepared(self.prepare(raw_dn))

    def set_calibration(self, calibration_log_var) -> None:
        """Replace the calibration offsets (natural log of the variance scale per output)."""
        cal = tuple(float(v) for v in calibration_log_var)
        self.config = dataclasses.replace(self.config, calibration_log_var=cal)
        with torch.no_grad():
            self.log_var_offset.copy_(2.0 * torch.log(self.scale_px) + torch.tensor(cal))


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))
