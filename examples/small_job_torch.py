"""Render a small job and read it back into torch as a training loop would: a DataLoader over the shards.

    .venv/bin/python examples/small_job_torch.py --out out/examples/job
    .venv/bin/python examples/small_job_torch.py --out out/examples/job4 --set job.episodes=4 \
        --set camera.resolution_px=[128,128]
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

import marsopnav

LABELS = ("center_x_px", "center_y_px", "radius_px", "valid")


def to_tensors(image: np.ndarray, labels: dict):
    """One sample as a float image (1, H, W), scaled to [0, 1] by its integer type, and a (3,) target in pixels."""
    scale = float(np.iinfo(image.dtype).max) if image.dtype.kind == "u" else 1.0
    x = torch.from_numpy(image.astype(np.float32) / scale)[None]
    target = torch.tensor([np.nan if labels[k] is None else labels[k] for k in LABELS[:3]], dtype=torch.float32)
    return x, target, bool(labels["valid"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", default="quick", help="job TOML or preset (default: quick)")
    parser.add_argument("--out", type=Path, default=Path("out/examples/job"), help="dataset directory (empty)")
    parser.add_argument("--workers", type=int, default=None, help="render workers (default: one per core)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="job override")
    args = parser.parse_args()

    summary = marsopnav.render_job(
        args.job, out=args.out, overrides=["job.episodes=2", *args.set], workers=args.workers, resume=True
    )
    print(
        f"{summary.counts['rendered']} samples ({summary.counts['valid']} valid) in {args.out}, "
        f"complete={summary.complete}"
    )
    dataset = marsopnav.open_dataset(args.out, labels=LABELS, transform=to_tensors)
    loader = DataLoader(dataset, batch_size=4, shuffle=True, generator=torch.Generator().manual_seed(0))
    for images, targets, valid in loader:
        print(
            f"batch: images {tuple(images.shape)} {images.dtype}, targets {tuple(targets.shape)} "
            f"(x, y, radius px), {int(valid.sum())} valid; mean radius {targets[valid, 2].mean():.2f} px"
        )


if __name__ == "__main__":
    main()
