"""Inspection of a dataset directory: counts, schema, label ranges and histograms, verification, contact sheets.

The summary reads the shards the manifest lists (page checksums verified) and reports missing ones: a dataset is
``complete`` only when the manifest says so and every listed shard is on disk.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from .shards import (
    IMAGE_COLUMNS,
    MANIFEST,
    DatasetShards,
    ShardError,
    dataset_shards,
    invalid_reason,
    read_manifest,
    shard_files,
    verify_shard,
)

#: Label columns summarized and plotted (the drawn noise parameters are added automatically).
SUMMARY_COLUMNS = (
    "range_km",
    "radius_px",
    "phase_deg",
    "center_x_px",
    "center_y_px",
    "lit_limb_fraction",
    "exposure_s",
)


def _label_table(shards: DatasetShards) -> pa.Table:
    tables = []
    for reader in shards.readers():
        cols = [n for n in reader.schema().names if n not in IMAGE_COLUMNS]
        tables.extend(reader.read(g, cols) for g in range(reader.num_row_groups))
    try:
        return pa.concat_tables(tables, promote_options="permissive")
    except pa.ArrowException as exc:
        raise ShardError(f"{shards.directory}: shards disagree on their columns ({exc})") from None


def summarize(directory: Path, bins: int = 10) -> dict:
    """Counts, schema, per-column ranges and histograms, and the invalid samples with their reasons."""
    directory = Path(directory)
    shards = dataset_shards(directory, allow_missing=True, warn=False)
    manifest = shards.manifest
    t = _label_table(shards)
    schema = shards.open(0).schema()
    candidates = list(SUMMARY_COLUMNS) + [n for n in t.column_names if n.startswith("drawn.")]
    numeric = [
        c
        for c in candidates
        if c in t.column_names
        and (pa.types.is_floating(t.schema.field(c).type) or pa.types.is_integer(t.schema.field(c).type))
    ]
    stats = {}
    for c in numeric:
        x = np.asarray(t.column(c).to_numpy(zero_copy_only=False), dtype=float)
        x = x[np.isfinite(x)]
        if x.size == 0:
            continue
        lo, hi = float(x.min()), float(x.max())
        if hi - lo <= 1e-9 * max(1.0, abs(lo), abs(hi)):  # equal up to rounding: one bin around the value
            lo, hi = lo - 0.5, hi + 0.5
        counts, edges = np.histogram(x, bins=bins, range=(lo, hi))
        stats[c] = {
            "min": float(x.min()),
            "max": float(x.max()),
            "mean": float(x.mean()),
            "std": float(x.std()),
            "histogram": {"counts": counts.tolist(), "edges": edges.tolist()},
        }
    rows = t.select(["sample_id", "valid", "in_shadow", "disk_in_frame", "lit_disk_visible"]).to_pylist()
    invalid = [{"sample_id": r["sample_id"], "reason": invalid_reason(r)} for r in rows if not r["valid"]]
    return {
        "directory": str(directory),
        "job": manifest["job"]["job"]["name"],
        "job_sha256": manifest["job_sha256"],
        "complete": bool(manifest["complete"]) and not shards.missing,
        "samples_expected": manifest["n_samples"],
        "samples_present": t.num_rows,
        "shards_expected": manifest["n_shards"],
        "shards_present": len(shards.paths),
        "shards_missing": shards.missing,
        "shards_unlisted": shards.unlisted,
        "counts": manifest.get("counts", {}),
        "schema": {f.name: str(f.type) for f in schema},
        "disk_in_frame": {
            k: int(v)
            for k, v in zip(*np.unique(t.column("disk_in_frame").to_numpy(zero_copy_only=False), return_counts=True))
        },
        "columns": stats,
        "invalid": invalid,
    }


def verify(directory: Path) -> list[str]:
    """Every problem found: missing or extra shards, sha256, page checksums, undecodable images."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    if manifest is None:
        return [f"{directory}: no {MANIFEST}"]
    problems = []
    on_disk = {p.name for p in shard_files(directory)}
    for name, entry in sorted(manifest["shards"].items()):
        problems += verify_shard(directory / name, entry, manifest["job_sha256"])
    for name in sorted(on_disk - set(manifest["shards"])):
        problems.append(f"{name}: on disk but not in the manifest (an interrupted run: --resume adopts or redoes it)")
    if not manifest.get("complete"):
        missing = manifest["n_shards"] - len(manifest["shards"])
        problems.append(
            f"the job is incomplete: {missing} of {manifest['n_shards']} shards not rendered (use --resume)"
        )
    return problems


def to_display(image: np.ndarray) -> np.ndarray:
    """8-bit grey view of a DN or electron image (linear stretch to the 99.9th percentile)."""
    img = image.astype(np.float64)
    if img.ndim == 3:
        img = img.mean(axis=2)
    lo = np.percentile(img, 1)
    hi = max(np.percentile(img, 99.9), lo + 1e-9)
    return np.clip((img - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)


def _picked_rows(shards: DatasetShards, picks: set, columns: list[str]):
    """``(reader, row)`` for the rows whose ``sample_id`` is in ``picks``, reading only the row groups holding them."""
    for reader in shards.readers():
        for g in range(reader.num_row_groups):
            ids = reader.read(g, ["sample_id"]).column(0).to_pylist()
            wanted = [k for k, sid in enumerate(ids) if sid in picks]
            if wanted:
                for row in reader.read(g, columns).take(wanted).to_pylist():
                    yield reader, row


def contact_sheet(directory: Path, path: Path, n: int = 16, tile_px: int = 256) -> Path:
    """A grid of ``n`` samples spread over the dataset, each with its CAD circle (green) and limb ellipse (red)."""
    import cv2

    directory = Path(directory)
    wanted = [
        "sample_id",
        "image",
        "image_shape",
        "image_dtype",
        "center_x_px",
        "center_y_px",
        "radius_px",
        "ellipse_center_x_px",
        "ellipse_center_y_px",
        "ellipse_semi_major_px",
        "ellipse_semi_minor_px",
        "ellipse_angle_deg",
        "phase_deg",
        "range_km",
        "valid",
    ]
    shards = dataset_shards(directory, allow_missing=True, warn=False)
    total = shards.manifest["n_samples"]
    picks = set(np.linspace(0, max(total - 1, 0), num=min(n, max(total, 1))).round().astype(int).tolist())
    tiles = []
    for reader, row in _picked_rows(shards, picks, wanted):
        img = to_display(reader.decode(row))
        h, w = img.shape
        scale = tile_px / max(h, w)
        tile = cv2.cvtColor(
            cv2.resize(img, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA), cv2.COLOR_GRAY2BGR
        )

        def px(v, scale=scale):
            # Image pixel centres are at integers and so are the tile's: x_tile = (x + 0.5) scale - 0.5.
            return int(round(((v + 0.5) * scale - 0.5) * 16))  # 4 fractional bits

        if row["center_x_px"] is not None and np.isfinite(row["center_x_px"]):
            cv2.circle(
                tile,
                (px(row["center_x_px"]), px(row["center_y_px"])),
                int(round(row["radius_px"] * scale * 16)),
                (0, 200, 0),
                1,
                cv2.LINE_AA,
                4,
            )
        if row["ellipse_semi_major_px"] is not None and np.isfinite(row["ellipse_semi_major_px"] or np.nan):
            cv2.ellipse(
                tile,
                (px(row["ellipse_center_x_px"]), px(row["ellipse_center_y_px"])),
                (
                    int(round(row["ellipse_semi_major_px"] * scale * 16)),
                    int(round(row["ellipse_semi_minor_px"] * scale * 16)),
                ),
                row["ellipse_angle_deg"],
                0,
                360,
                (0, 0, 230),
                1,
                cv2.LINE_AA,
                4,
            )
        text = f"#{row['sample_id']} {row['range_km']:.0f} km {row['phase_deg']:.0f} deg" + (
            "" if row["valid"] else " INVALID"
        )
        cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    if not tiles:
        raise ShardError(f"{directory}: no samples to show")
    cols = int(np.ceil(np.sqrt(len(tiles))))
    rows_n = int(np.ceil(len(tiles) / cols))
    sheet = np.zeros((rows_n * tile_px, cols * tile_px, 3), np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, cols)
        sheet[r * tile_px : r * tile_px + tile.shape[0], c * tile_px : c * tile_px + tile.shape[1]] = tile
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), sheet):
        raise OSError(f"could not write {path}")
    return path


def plot_histograms(summary: dict, directory: Path) -> list[Path]:
    """One PNG histogram per summarized column."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, st in summary["columns"].items():
        h = st["histogram"]
        fig, ax = plt.subplots(figsize=(4, 3))
        edges = np.asarray(h["edges"])
        ax.bar(edges[:-1], h["counts"], width=np.diff(edges), align="edge", edgecolor="k")
        ax.set_xlabel(name)
        ax.set_ylabel("samples")
        fig.tight_layout()
        p = directory / f"{name.replace('.', '_')}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths
