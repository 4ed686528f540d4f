"""Exports of a dataset: PNG-16 files with Basilisk's ``data.csv``, or Hugging Face-style Parquet.

* ``png``: ``OUT/images/<sample_id>.png`` (the DN image, 8- or 16-bit as stored) and ``OUT/data.csv`` in the column
  layout of Basilisk's CNN image generator (``examples/OpNavScenarios/scenariosOpNav/CNN_ImageGen``):
  ``Filename, Valid, X_p, Y_p, rho_p, r_BN_N_1, r_BN_N_2, r_BN_N_3`` with the CAD centre and radius in pixels and
  the spacecraft's inertial position in metres; ``OUT/labels.csv`` carries every scalar label as well.
* ``hf``: ``OUT/data/train-00000.parquet``... with an ``image`` struct ``{bytes: PNG, path}`` (the layout that
  ``datasets.load_dataset("parquet", data_files=...)`` decodes as an Image feature) and the scalar labels.

An export is written into a temporary directory beside ``OUT`` and renamed onto it only when complete: a damaged
or missing shard (named in the :class:`ShardError`) leaves no partial export behind.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .shards import IMAGE_COLUMNS, DatasetShards, ShardError, dataset_shards

FORMATS = ("png", "hf")
PATH_KEYS = {"csv", "images", "files"}
BASILISK_COLUMNS = ["Filename", "Valid", "X_p", "Y_p", "rho_p", "r_BN_N_1", "r_BN_N_2", "r_BN_N_3"]


def _png_bytes(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image[:, :, ::-1] if image.ndim == 3 else image)  # RGB -> OpenCV's BGR
    if not ok:
        raise OSError("PNG encoding failed")
    return buf.tobytes()


def _scalar_columns(shards: DatasetShards) -> list[str]:
    schema = shards.open(0).schema()
    out = []
    for f in schema:
        if f.name in IMAGE_COLUMNS or f.name.endswith("_shape") or f.name.endswith("_dtype"):
            continue
        if pa.types.is_list(f.type):
            continue
        out.append(f.name)
    return out


def _rows(shards: DatasetShards, columns: list[str]):
    """``(reader, row)`` for every sample in order (images still encoded)."""
    for reader in shards.readers():
        for g in range(reader.num_row_groups):
            for row in reader.read(g, columns).to_pylist():
                yield reader, row


def export(directory: Path, fmt: str, out: Path) -> dict:
    """Export ``directory`` to ``out`` in format ``fmt``; returns a summary (files written, samples)."""
    directory, out = Path(directory), Path(out)
    if fmt not in FORMATS:
        raise ShardError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ShardError(f"--out {out} is not an empty directory; choose an empty or new one")
    shards = dataset_shards(directory)
    head = shards.open(0)
    columns = [n for n in head.schema().names if not n.startswith("electrons")]
    first = head.read(0, ["image_dtype"]).column(0)[0].as_py()
    head.close()
    if first not in ("uint8", "uint16"):
        raise ShardError(
            f"{directory} stores {first} images (sensor mode 'none'); PNG and HF exports need the 8- or "
            "16-bit images of a physical or paper-basilisk sensor"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        scalars = _scalar_columns(shards)
        info = (_export_png if fmt == "png" else _export_hf)(shards, tmp, scalars, columns)
        if out.exists():
            out.rmdir()  # empty, checked above
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for key in PATH_KEYS.intersection(info):  # relative to the export's root
        info[key] = [str(out / p) for p in info[key]] if isinstance(info[key], list) else str(out / info[key])
    return info


def _export_png(shards: DatasetShards, out: Path, scalars: list[str], columns: list[str]) -> dict:
    from marsopnav.renderer.imageio import write_png

    images = out / "images"
    images.mkdir()
    n = 0
    with open(out / "data.csv", "w", newline="") as fb, open(out / "labels.csv", "w", newline="") as fl:
        wb = csv.writer(fb)
        wb.writerow(BASILISK_COLUMNS)
        wl = csv.DictWriter(fl, fieldnames=["Filename"] + scalars, extrasaction="ignore")
        wl.writeheader()
        for reader, row in _rows(shards, columns):
            name = f"{row['sample_id']:08d}.png"
            write_png(images / name, reader.decode(row))
            r_m = np.asarray(row["position_km"]) * 1e3
            wb.writerow([name, int(bool(row["valid"])), row["center_x_px"], row["center_y_px"], row["radius_px"], *r_m])
            wl.writerow({"Filename": name, **{k: row[k] for k in scalars}})
            n += 1
    return {"format": "png", "samples": n, "csv": "data.csv", "images": "images"}


def _hf_features(table: pa.Table) -> dict:
    """Hugging Face ``Features`` JSON for the table: ``image`` as an Image feature, scalars as Values."""
    names = {
        pa.float64(): "float64",
        pa.int64(): "int64",
        pa.int32(): "int32",
        pa.bool_(): "bool",
        pa.string(): "string",
    }
    feats = {"image": {"_type": "Image"}}
    for f in table.schema:
        if f.name != "image":
            feats[f.name] = {"dtype": names.get(f.type, "string"), "_type": "Value"}
    return feats


def _export_hf(shards: DatasetShards, out: Path, scalars: list[str], columns: list[str]) -> dict:
    data = out / "data"
    data.mkdir()
    written = []
    image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    n = 0
    for k, reader in enumerate(shards.readers()):
        batches = []
        for g in range(reader.num_row_groups):
            for row in reader.read(g, columns).to_pylist():
                img = reader.decode(row)
                batches.append(
                    {
                        "image": {"bytes": _png_bytes(img), "path": f"{row['sample_id']:08d}.png"},
                        **{c: row[c] for c in scalars},
                    }
                )
        columns_out = {"image": pa.array([b["image"] for b in batches], type=image_type)}
        for c in scalars:
            columns_out[c] = pa.array([b[c] for b in batches])
        table = pa.table(columns_out)
        table = table.replace_schema_metadata(
            {b"huggingface": json.dumps({"info": {"features": _hf_features(table)}}).encode()}
        )
        path = data / f"train-{k:05d}.parquet"
        pq.write_table(table, path, compression="zstd")
        written.append(str(path.relative_to(out)))
        n += len(batches)
    return {"format": "hf", "samples": n, "files": written}
