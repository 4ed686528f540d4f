"""From the factory's shards to training arrays: valid samples, the input calibration, the episode split, and the
flip / rotation augmentation that moves the labels with the disk.

Conventions (:mod:`marsopnav.scenes.frames`): an image is indexed ``image[j, i]`` (row j, column i); pixel (i, j)
has its centre at x = i, y = j and covers [i - 0.5, i + 0.5] in x, so an image of width W spans [-0.5, W - 0.5] and
a left-right mirror maps x to W - 1 - x exactly.

What the model sees is the image only, ``(B, 1, H, W)`` raw DN. A colour frame ``(H, W, 3)`` (the colour Basilisk
mode stores R, G, B) becomes the mean of its three channels, the intensity the project's real-frame reader fits its
geometry on (:mod:`marsopnav.fidelity`); a Bayer mosaic ``(H, W)`` from a physical colour sensor is fed as it is, one
sample per pixel (an average pooling by an even factor then sees (R + 2 G + B) / 4 per 2 x 2 cell).

The input normalisation comes from the shards' calibration columns (``sensor_mode`` and the ``sensor`` JSON):

| ``sensor_mode`` | black offset, DN | scale, DN |
|---|---|---|
| ``physical`` | ``black_offset_dn`` | ``2^bit_depth - 1 - black_offset_dn`` |
| ``basilisk`` (8 bit) | ``15 x dark_current`` (Basilisk's dark offset, REFERENCE section 2) | ``255 - black`` |
| ``none`` (e-/s) | 0 | the 99.9th percentile of the training images' non-zero pixels |
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import OUTPUTS
from .errors import SensorMismatchError, TrainingDataError

LABELS = OUTPUTS
#: Per-sample columns kept beside the labels (for evaluation bins and the split).
META_COLUMNS = ("sample_id", "episode", "valid", "range_km", "phase_deg", "sensor_mode", "sensor")
#: The pinhole intrinsics (px) the limb refinement needs; read when the shards have them.
INTRINSICS_COLUMNS = ("fx_px", "fy_px", "cx_px", "cy_px")


def to_grey(image: np.ndarray) -> np.ndarray:
    """``(H, W)`` or ``(H, W, 3)`` (R, G, B) -> ``(H, W)`` float32 DN (the mean of the channels for colour)."""
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[-1] == 3:
        return a.astype(np.float32).mean(axis=-1)
    if a.ndim != 2:
        raise TrainingDataError(f"an image must be (H, W) or (H, W, 3), got shape {a.shape}")
    return a.astype(np.float32)


def sensor_calibration(sensor_mode: str, sensor_json: str | None) -> tuple[float | None, float | None]:
    """(black offset DN, scale DN) of one sample from its calibration columns; (None, None) for ``none`` (the scale
    then comes from the data, see the module docstring)."""
    params = json.loads(sensor_json) if sensor_json else {}
    if sensor_mode == "physical":
        black = float(params.get("black_offset_dn", 0.0))
        return black, float((1 << int(params.get("bit_depth", 12))) - 1) - black
    if sensor_mode == "basilisk":
        black = 15.0 * float(params.get("dark_current", 0.0))
        return black, 255.0 - black
    if sensor_mode == "none":
        return None, None
    raise TrainingDataError(f"unknown sensor_mode {sensor_mode!r} in the shards")


def sensor_bit_depth(sensor_mode: str, sensor_json: str | None) -> int | None:
    """Bits per sample of one shard row's sensor (8 for Basilisk's mode, None for the e-/s images of ``none``)."""
    if sensor_mode == "basilisk":
        return 8
    if sensor_mode == "physical":
        return int((json.loads(sensor_json) if sensor_json else {}).get("bit_depth", 12))
    return None


def _sensor_name(mode: str, bits: int | None) -> str:
    return f"{mode} sensor mode, {bits}-bit" if bits else f"{mode} sensor mode"


def check_sensor(config, sensor_mode: str, sensor_json: str | None, where: str = "the data") -> None:
    """Refuse frames of another sensor than the model's training shards: :class:`SensorMismatchError` (exit 2)
    naming both when ``sensor_mode`` or the bit depth differs from ``config``'s (a MarsNetConfig). Models that did
    not record their sensor (``config.sensor_mode`` None) accept everything."""
    if config.sensor_mode is None:
        return
    bits = sensor_bit_depth(sensor_mode, sensor_json)
    if sensor_mode != config.sensor_mode or bits != config.bit_depth:
        raise SensorMismatchError(
            f"{where}: frames of the {_sensor_name(sensor_mode, bits)}, but the model {config.name} was trained on "
            f"{_sensor_name(config.sensor_mode, config.bit_depth)} frames (its input normalisation, black "
            f"{config.black_offset_dn:g} DN and scale {config.scale_dn:g} DN, fits only those); train a model on "
            "shards of this sensor"
        )


@dataclass
class SampleSet:
    """The valid samples of one or more dataset directories, in memory.

    ``images``: list of ``(H, W)`` arrays as stored (uint8 / uint16 DN, float32 e-/s; colour as float32 grey);
    ``labels``: ``(N, 3)`` float64 px in :data:`LABELS` order;
    ``meta``: per-sample arrays (``dataset`` index, ``episode``, ``sample_id``, ``range_km``, ``phase_deg`` and every
    numeric ``drawn.*`` dispersion); ``skipped``: invalid samples left out, per directory.
    """

    directories: list[str]
    images: list[np.ndarray]
    labels: np.ndarray
    meta: dict[str, np.ndarray]
    skipped: list[int]
    manifests_sha256: list[str]
    #: Per directory: whether its job was complete (every shard rendered) when read.
    complete: list[bool]
    black_offset_dn: float
    scale_dn: float
    sensor_mode: str
    input_shape_px: tuple[int, int]
    notes: list[str] = field(default_factory=list)
    #: (f_x, f_y, c_x, c_y) px when every sample has the same pinhole intrinsics, else None.
    intrinsics_px: tuple[float, float, float, float] | None = None
    bit_depth: int | None = None

    def __len__(self) -> int:
        return len(self.images)


def dataset_columns(directory) -> list[str]:
    """The shard columns of a dataset directory; :class:`TrainingDataError` when it is not a dataset with shards
    holding the label and calibration columns."""
    import pyarrow.parquet as pq

    from marsopnav.datasets.shards import ShardError, read_manifest, shard_files

    d = Path(directory)
    if not d.is_dir():
        raise TrainingDataError(f"{d}: no such dataset directory")
    try:
        if read_manifest(d) is None:
            raise TrainingDataError(f"{d}: not a marsopnav dataset (no manifest.json)")
    except ShardError as exc:
        raise TrainingDataError(str(exc)) from None
    files = shard_files(d)
    if not files:
        raise TrainingDataError(f"{d}: no shards (shard-*.parquet) in this directory")
    names = pq.ParquetFile(files[0]).schema_arrow.names
    missing = [c for c in (*LABELS, *META_COLUMNS) if c not in names]
    if missing:
        raise TrainingDataError(f"{d}: the shards lack the column(s) {', '.join(missing)}")
    return names


class DatasetSamples:
    """Iterate ``(image, labels)`` over one dataset directory in sample order, images as stored (see
    :func:`to_grey` for colour), labels holding :data:`LABELS`, :data:`META_COLUMNS` and every ``drawn.*`` column.

    With ``valid_only`` the invalid samples are skipped and counted in ``skipped`` (complete after one pass).
    ``allow_missing`` reads a dataset whose job is not finished (the shards its manifest lists so far).
    """

    def __init__(self, directory, valid_only: bool = True, allow_missing: bool = False):
        self.directory = Path(directory)
        names = dataset_columns(self.directory)
        self.drawn = [c for c in names if c.startswith("drawn.")]
        self.intrinsics = [c for c in INTRINSICS_COLUMNS if c in names]
        self.valid_only, self.allow_missing = valid_only, allow_missing
        self.skipped = 0

    def __iter__(self):
        from marsopnav.datasets import iterable

        self.skipped = 0
        for image, lab in iterable(
            self.directory,
            labels=(*LABELS, *META_COLUMNS, *self.intrinsics, *self.drawn),
            allow_missing=self.allow_missing,
        ):
            if self.valid_only and not lab["valid"]:
                self.skipped += 1
                continue
            yield image, lab


def load_samples(
    directories, expect_shape_px: tuple[int, int] | None = None, progress=None, allow_missing: bool = False
) -> SampleSet:
    """Read every valid sample of ``directories`` (dataset directories of ``marsopnav render``) into memory.

    Raises :class:`TrainingDataError` for a directory with no manifest, no shards or no valid sample, images of
    different sizes (or other than ``expect_shape_px``), or shards of different sensor modes. ``progress(n)`` is
    called after each sample read; ``allow_missing`` as in :class:`DatasetSamples`.
    """
    from marsopnav.datasets.shards import read_manifest, sha256_file

    images, labels, skipped, shas, complete = [], [], [], [], []
    meta: dict[str, list] = {"dataset": [], "episode": [], "sample_id": [], "range_km": [], "phase_deg": []}
    blacks, scales, modes, bits, intrinsics = [], [], set(), set(), set()
    shape = tuple(expect_shape_px) if expect_shape_px is not None else None
    for di, d in enumerate(directories):
        samples = DatasetSamples(d, allow_missing=allow_missing)
        for c in samples.drawn:
            meta.setdefault(c, [np.nan] * len(meta["dataset"]))
        n_valid = 0
        for image, lab in samples:
            image = np.asarray(image)
            if image.ndim == 3:
                image = to_grey(image)
            if shape is None:
                shape = image.shape
            if image.shape != shape:
                raise TrainingDataError(
                    f"{d}: sample {lab['sample_id']} is {image.shape[1]} x {image.shape[0]} px "
                    f"(W x H), expected {shape[1]} x {shape[0]} px like the model / the first "
                    f"dataset; train one model per resolution"
                )
            modes.add(lab["sensor_mode"])
            bits.add(sensor_bit_depth(lab["sensor_mode"], lab["sensor"]))
            intrinsics.add(tuple(lab.get(c) for c in INTRINSICS_COLUMNS))
            b, s = sensor_calibration(lab["sensor_mode"], lab["sensor"])
            blacks.append(b)
            scales.append(s)
            images.append(image)
            labels.append([lab[k] for k in LABELS])
            meta["dataset"].append(di)
            for k in ("episode", "sample_id", "range_km", "phase_deg"):
                meta[k].append(lab[k])
            for k in meta:
                if k.startswith("drawn."):
                    v = lab.get(k)
                    meta[k].append(float(v) if isinstance(v, (int, float)) else np.nan)
            n_valid += 1
            if progress is not None:
                progress(len(images))
        if n_valid == 0:
            raise TrainingDataError(
                f"{d}: no valid samples ({samples.skipped} invalid: out of frame, in shadow or unlit)"
            )
        skipped.append(samples.skipped)
        shas.append(sha256_file(Path(d) / "manifest.json"))
        complete.append(bool(read_manifest(Path(d)).get("complete", False)))
    if len(modes) > 1:
        raise TrainingDataError(
            f"{', '.join(map(str, directories))}: shards of different sensor modes "
            f"({', '.join(sorted(modes))}); the input normalisation must be one"
        )
    mode = modes.pop()
    notes = []
    if len(bits) > 1:
        raise TrainingDataError(
            f"{', '.join(map(str, directories))}: shards of different bit depths ({', '.join(map(str, sorted(bits)))})"
        )
    camera = intrinsics.pop() if len(intrinsics) == 1 else None
    if camera is not None and any(v is None for v in camera):
        camera = None
    if camera is None:
        notes.append("the shards do not share one set of pinhole intrinsics: no limb refinement")
    if mode == "none":
        lit = np.concatenate([im[im > 0].ravel() for im in images[:256]])
        black, scale = 0.0, float(np.percentile(lit, 99.9)) if lit.size else 1.0
        notes.append(f"no sensor: e-/s images scaled by their 99.9th percentile, {scale:.4g} e-/s")
    else:
        black = float(np.median(blacks))
        scale = float(np.median(scales))
        if len(set(blacks)) > 1:
            notes.append(
                f"black offsets {min(blacks):g}-{max(blacks):g} DN in the shards: the median {black:g} is used"
            )
    return SampleSet(
        directories=[str(Path(d)) for d in directories],
        images=images,
        labels=np.asarray(labels, dtype=np.float64).reshape(-1, 3),
        meta={k: np.asarray(v) for k, v in meta.items()},
        skipped=skipped,
        manifests_sha256=shas,
        complete=complete,
        black_offset_dn=black,
        scale_dn=scale,
        sensor_mode=mode,
        input_shape_px=tuple(shape),
        notes=notes,
        intrinsics_px=None if camera is None else tuple(float(v) for v in camera),
        bit_depth=bits.pop(),
    )


def episode_split(dataset: np.ndarray, episode: np.ndarray, val_fraction: float, seed: int):
    """Indices (train, val) with whole episodes on one side; episodes are (dataset, episode) pairs. Also returns the
    validation episodes.

    Each dataset is split on its own: ``round(val_fraction x its episodes)`` of them (at least one, and never all)
    drawn at random with ``seed`` and the dataset's position. So the first dataset's split is the one a run on it
    alone gets, and adding a dataset (a fine-tune with ``--init`` on more data) moves none of the earlier run's
    training episodes into validation, where the initial weights would have seen them. When no dataset has two
    episodes, the draw is over all episodes together.
    """
    keys = np.stack([np.asarray(dataset), np.asarray(episode)], axis=1)
    uniq = np.unique(keys, axis=0)
    if len(uniq) < 2:
        raise TrainingDataError(
            f"the data hold {len(uniq)} episode(s) with valid samples: a split by episode needs at least 2"
        )
    groups = [uniq[uniq[:, 0] == d] for d in np.unique(uniq[:, 0])]
    if all(len(g) < 2 for g in groups):
        groups = [uniq]
    val_keys = []
    for position, g in enumerate(groups):
        if len(g) < 2:
            continue
        n_val = min(len(g) - 1, max(1, int(round(val_fraction * len(g)))))
        spawn = (0x5,) if position == 0 else (0x5, position)
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=spawn))
        val_keys.append(g[np.sort(rng.permutation(len(g))[:n_val])])
    val_keys = np.concatenate(val_keys)
    is_val = (keys[:, None, :] == val_keys[None, :, :]).all(-1).any(-1)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val), [tuple(int(v) for v in k) for k in val_keys]


# ---------------------------------------------------------------------------------------------------------
# The dihedral augmentation: a left-right mirror, then k quarter turns (as numpy.rot90 / torch.rot90 on (row, col)).


def dihedral_count(shape_px: tuple[int, int]) -> int:
    """Transforms that keep an (H, W) image's shape: 8 for a square, 4 (mirror and half turns) otherwise."""
    return 8 if shape_px[0] == shape_px[1] else 4


def dihedral_params(index: int, shape_px: tuple[int, int]) -> tuple[bool, int]:
    """(mirror, quarter turns) of transform ``index``: index 0 is the identity."""
    if shape_px[0] == shape_px[1]:
        return bool(index & 1), index >> 1
    return bool(index & 1), 2 * (index >> 1)


def dihedral_image(image, mirror: bool, turns: int):
    """Mirror the last axis (columns) if asked, then rotate ``turns`` quarter turns as ``numpy.rot90`` does on the
    last two axes. Works on NumPy arrays and torch tensors of shape ``(..., H, W)``."""
    if hasattr(image, "flip"):  # torch
        x = image.flip(-1) if mirror else image
        return x.rot90(turns % 4, dims=(-2, -1)) if turns % 4 else x
    x = image[..., ::-1] if mirror else image
    return np.rot90(x, turns % 4, axes=(-2, -1)) if turns % 4 else x


def dihedral_labels(center_xy_px, mirror: bool, turns: int, shape_px: tuple[int, int]) -> np.ndarray:
    """The CAD centre ``(..., 2)`` (x, y) px after :func:`dihedral_image` on an (H, W) image; the radius is unchanged.

    A mirror maps x to W - 1 - x. One ``numpy.rot90`` turn takes element [j, i] of an (H, W) array to
    [W - 1 - i, j] of the (W, H) result, so (x, y) -> (y, W - 1 - x), with the width now H.
    """
    xy = np.array(center_xy_px, dtype=np.float64, copy=True)
    h, w = shape_px
    if mirror:
        xy[..., 0] = w - 1 - xy[..., 0]
    for _ in range(turns % 4):
        x, y = xy[..., 0].copy(), xy[..., 1].copy()
        xy[..., 0], xy[..., 1] = y, w - 1 - x
        h, w = w, h
    return xy
