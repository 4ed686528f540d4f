"""The configuration of a MarsNet (constructor arguments, input calibration, output calibration) and the named
presets; torch-free, so a predictor on onnxruntime or OpenCV never imports torch. The network is in
:mod:`marsopnav.model.network`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from .errors import ModelConfigError

#: Outputs in head order; the log-variances follow in the same order.
OUTPUTS = ("center_x_px", "center_y_px", "radius_px")


@dataclass(frozen=True)
class MarsNetConfig:
    """Constructor arguments of :class:`MarsNet`; everything a checkpoint needs to rebuild the net.

    ``input_shape_px`` is (H, W) of the raw image; ``black_offset_dn`` and ``scale_dn`` the input normalisation.
    """

    name: str
    input_shape_px: tuple[int, int] = (512, 512)
    downsample: int = 1
    widths: tuple[int, ...] = (16, 32, 64, 128, 256)
    #: ResNet blocks after each down-convolution: one number for every stage, or one per width.
    blocks_per_stage: int | tuple[int, ...] = 3
    dropout: float = 0.5
    leaky_slope: float = 0.01
    black_offset_dn: float = 0.0
    scale_dn: float = 255.0
    #: Take the black level from each image (the minimum of its 16 x 16-pixel block means: a block of sky or night
    #: side, hot pixels and cosmic rays averaged away) instead of ``black_offset_dn``, so a frame with another dark
    #: pedestal than the training shards' is normalised the same way. On the training shards it equals
    #: ``black_offset_dn``.
    estimate_black: bool = False
    calibration_log_var: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Limb refinement (:mod:`marsopnav.model.refine`): unrolled iterations (0: the paper's pure regression), the
    #: gate width of each (full-resolution px; one per iteration), the pooling before the gradient, the camera's
    #: (f_x, f_y, c_x, c_y) px the fit needs, its error model (a factor on the fit's statistical covariance, a
    #: variance floor px^2 per output), and the refined outputs' calibration (a variance floor px^2 and a
    #: log-variance offset per output), fitted on the validation split.
    refine_iterations: int = 0
    refine_bands_px: tuple[float, ...] = (8.0, 4.0, 2.5)
    refine_pool: int = 2
    intrinsics_px: tuple[float, float, float, float] | None = None
    refine_noise_scale: float = 1.0
    refine_floor_px2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    refine_calibration_log_var: tuple[float, float, float] = (0.0, 0.0, 0.0)
    refine_output_floor_px2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: The coefficient of the arc term added to each output's variance, ``c v_arc^p`` with ``v_arc`` the fit's arc
    #: covariance per px^2 of arc error (dimensionless), so ``c v_arc^p`` is px^2 for any ``p``
    #: (:func:`marsopnav.model.calibration.fit_refinement_error_model`).
    refine_output_arc_px2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: The power of the fit's arc variance in that term (1 or 2, fitted on the validation split).
    refine_output_arc_power: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: The learned bias correction of the fit, ``(9, 3)`` px (:func:`marsopnav.model.refine.bias_features`); empty:
    #: none.
    refine_bias_px: tuple = ()
    #: The training shards' sensor: ``sensor_mode`` (physical, basilisk, none) and bit depth; a dataset of another
    #: sensor is refused (:func:`marsopnav.model.data.check_sensor`). None: not recorded (older models).
    sensor_mode: str | None = None
    bit_depth: int | None = None
    extra: dict = field(default_factory=dict)

    @property
    def stage_blocks(self) -> tuple[int, ...]:
        """The ResNet blocks of each stage (one per width)."""
        b = self.blocks_per_stage
        return tuple(int(v) for v in b) if isinstance(b, (tuple, list)) else (int(b),) * len(self.widths)

    @property
    def total_stride(self) -> int:
        return self.downsample * 2 ** len(self.widths)

    def validate(self) -> MarsNetConfig:
        """Raise :class:`ModelConfigError` naming the first bad argument; return ``self`` when all are valid."""
        h, w = self.input_shape_px
        if self.downsample < 1:
            raise ModelConfigError(f"downsample = {self.downsample}: must be >= 1")
        if not self.widths or any(c < 1 for c in self.widths):
            raise ModelConfigError(f"widths = {self.widths}: need at least one positive width")
        b = self.blocks_per_stage
        if isinstance(b, (tuple, list)) and len(b) != len(self.widths):
            raise ModelConfigError(
                f"blocks_per_stage = {tuple(b)}: give one number, or one per width ({len(self.widths)} widths)"
            )
        if any(v < 0 for v in self.stage_blocks):
            raise ModelConfigError(f"blocks_per_stage = {b}: must be >= 0")
        if not 0.0 <= self.dropout < 1.0:
            raise ModelConfigError(f"dropout = {self.dropout}: must lie in [0, 1)")
        if not self.scale_dn > 0:
            raise ModelConfigError(f"scale_dn = {self.scale_dn}: must be positive")
        if self.refine_iterations < 0:
            raise ModelConfigError(f"refine_iterations = {self.refine_iterations}: must be >= 0")
        if self.refine_iterations:
            if self.intrinsics_px is None:
                raise ModelConfigError(
                    f"{self.name}: the limb refinement needs the camera intrinsics (fx_px, fy_px, cx_px, cy_px "
                    "columns of the shards); set refine_iterations = 0 for the pure regression"
                )
            if not self.refine_bands_px or any(not b > 0 for b in self.refine_bands_px):
                raise ModelConfigError(f"refine_bands_px = {self.refine_bands_px}: need positive gate widths")
            if len(self.refine_bands_px) != self.refine_iterations:
                raise ModelConfigError(
                    f"refine_bands_px = {tuple(self.refine_bands_px)} gives {len(self.refine_bands_px)} gate widths "
                    f"but refine_iterations = {self.refine_iterations}: give one width per iteration (the last gate "
                    "sets the fit's covariance)"
                )
            if self.refine_pool < 1 or h % self.refine_pool or w % self.refine_pool:
                raise ModelConfigError(f"refine_pool = {self.refine_pool}: must be >= 1 and divide {h} x {w}")
        s = self.total_stride
        if h < s or w < s or h % s or w % s:
            raise ModelConfigError(
                f"{self.name}: input {h} x {w} px (H x W) is not a multiple of the total stride {s} "
                f"(downsample {self.downsample} x 2^{len(self.widths)} down-convolutions)"
            )
        return self

    def to_json(self) -> dict:
        d = asdict(self)
        d["input_shape_px"] = list(self.input_shape_px)
        d["widths"] = list(self.widths)
        if isinstance(self.blocks_per_stage, (tuple, list)):
            d["blocks_per_stage"] = list(self.blocks_per_stage)
        d["calibration_log_var"] = list(self.calibration_log_var)
        d["refine_bands_px"] = list(self.refine_bands_px)
        d["refine_calibration_log_var"] = list(self.refine_calibration_log_var)
        d["refine_floor_px2"] = list(self.refine_floor_px2)
        d["refine_output_floor_px2"] = list(self.refine_output_floor_px2)
        d["refine_output_arc_px2"] = list(self.refine_output_arc_px2)
        d["refine_output_arc_power"] = list(self.refine_output_arc_power)
        d["refine_bias_px"] = [list(row) for row in self.refine_bias_px]
        d["intrinsics_px"] = None if self.intrinsics_px is None else list(self.intrinsics_px)
        return d

    @property
    def bands_px(self) -> tuple[float, ...]:
        """The gate width of each of the ``refine_iterations`` iterations (:meth:`validate` requires one each)."""
        return tuple(self.refine_bands_px[: self.refine_iterations])

    @classmethod
    def from_json(cls, d: dict) -> MarsNetConfig:
        d = dict(d)
        d["input_shape_px"] = tuple(d["input_shape_px"])
        d["widths"] = tuple(d["widths"])
        if isinstance(d.get("blocks_per_stage"), list):
            d["blocks_per_stage"] = tuple(d["blocks_per_stage"])
        d["calibration_log_var"] = tuple(d.get("calibration_log_var", (0.0, 0.0, 0.0)))
        for k in (
            "refine_bands_px",
            "refine_calibration_log_var",
            "refine_floor_px2",
            "refine_output_floor_px2",
            "refine_output_arc_px2",
            "refine_output_arc_power",
            "intrinsics_px",
        ):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        d["refine_bias_px"] = tuple(tuple(row) for row in d.get("refine_bias_px", ()))
        return cls(**d)

    def architecture(self) -> dict:
        """The arguments that fix the weights' shapes (what ``--resume`` must match)."""
        return {
            k: v
            for k, v in self.to_json().items()
            if k in ("name", "input_shape_px", "downsample", "widths", "blocks_per_stage", "dropout", "leaky_slope")
        }


#: The named configurations. ``marsnet``: the paper's full-resolution net (dropout 1/2 in every block).
#: ``marsnet-lite``: average-pools the input by 4 (512 x 512 -> 128 x 128) and uses narrow widths, so 40 epochs over a
#: few thousand images train on a 2-core CPU in minutes, and one 512 x 512 frame runs in about a millisecond; its
#: dropout is 0.05, since 1/2 in every block held the centre error far above a pixel in trials on the factory's
#: Table 6 shards. The total stride 32 divides 512, and VMC's 640 x 480 too. ``marsnet-lite`` refines its circle
#: on the limb (3 iterations, :mod:`marsopnav.model.refine`); ``marsnet`` stays the paper's pure regression.
PRESETS = {
    "marsnet": dict(downsample=1, widths=(16, 32, 64, 128, 256), blocks_per_stage=3, dropout=0.5),
    "marsnet-lite": dict(
        downsample=4, widths=(8, 16, 32), blocks_per_stage=3, dropout=0.05, refine_iterations=3, estimate_black=True
    ),
}


def model_config(
    name: str,
    input_shape_px,
    black_offset_dn: float = 0.0,
    scale_dn: float = 255.0,
    intrinsics_px=None,
    **overrides,
) -> MarsNetConfig:
    """The named configuration for ``input_shape_px`` (H, W), validated; ``overrides`` replace preset arguments.

    ``intrinsics_px`` (f_x, f_y, c_x, c_y): the camera's, for the limb refinement; without them a preset that
    refines falls back to the pure regression (``refine_iterations = 0``).
    """
    if name not in PRESETS:
        raise ModelConfigError(f"unknown model {name!r}: expected one of {', '.join(sorted(PRESETS))}")
    args = dict(PRESETS[name], **overrides)
    if intrinsics_px is None:
        args["refine_iterations"] = 0
    else:
        args["intrinsics_px"] = tuple(float(v) for v in intrinsics_px)
    return MarsNetConfig(
        name=name,
        input_shape_px=tuple(int(v) for v in input_shape_px),
        black_offset_dn=float(black_offset_dn),
        scale_dn=float(scale_dn),
        **args,
    ).validate()


def multiply_adds(config: MarsNetConfig) -> int:
    """Multiply-adds of one forward pass (convolutions and the head; normalisation, pooling and BatchNorm left out)."""
    h, w = config.input_shape_px
    h, w = h // config.downsample, w // config.downsample
    total, c_in = 0, 1
    for c, blocks in zip(config.widths, config.stage_blocks):
        h, w = math.ceil(h / 2), math.ceil(w / 2)
        total += h * w * c_in * c * 9 + blocks * 2 * h * w * c * c * 9
        c_in = c
    return total + c_in * h * w * 6
