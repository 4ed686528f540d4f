"""Lossless image blobs for shards: byte-shuffle, then zstd (pyarrow's codec).

Byte shuffling (the HDF5/Blosc "shuffle" filter) groups the high and low bytes of 16-bit pixels, so zstd sees long
runs of similar high bytes. Measured on a 12-bit Mars frame: about 2.4x smaller, 1-2 ms to decode a 512 x 512
frame (REFERENCE section 6); PNG-16 about 2.0x and 15 ms. A blob carries no header: shape and dtype travel in their
own columns.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from marsopnav.scenes.errors import DataError

CODEC_NAME = "shuffle-zstd"
_ZSTD = pa.Codec("zstd", compression_level=3)
DTYPES = {"uint8": np.uint8, "uint16": np.uint16, "float32": np.float32}
_UINT = {1: np.uint8, 2: np.uint16, 4: np.uint32}


class CodecError(DataError, ValueError):
    """A blob that does not decode to the declared shape and dtype."""


def encode(image: np.ndarray) -> bytes:
    """Shuffle the bytes of ``image`` (C order) and compress them with zstd."""
    a = np.ascontiguousarray(image)
    if a.dtype.name not in DTYPES:
        raise CodecError(f"unsupported image dtype {a.dtype}")
    k = a.dtype.itemsize
    u = a.reshape(-1).view(_UINT[k])
    # Plane i holds byte i of every pixel (shifts avoid a slow strided transpose).
    planes = np.concatenate([((u >> (8 * i)) & 0xFF).astype(np.uint8) for i in range(k)])
    return _ZSTD.compress(planes, asbytes=True)


def decode(blob: bytes, shape, dtype: str) -> np.ndarray:
    """Inverse of :func:`encode`; :class:`CodecError` when the blob is corrupt or of the wrong size."""
    if dtype not in DTYPES:
        raise CodecError(f"unknown image dtype {dtype!r}")
    dt = np.dtype(DTYPES[dtype])
    n = int(np.prod(shape)) * dt.itemsize
    try:
        raw = _ZSTD.decompress(blob, decompressed_size=n, asbytes=True)
    except (pa.ArrowException, OSError) as exc:
        raise CodecError(f"zstd could not decode the image blob: {exc}") from None
    if len(raw) != n:
        raise CodecError(f"image blob decodes to {len(raw)} bytes, expected {n} for {tuple(shape)} {dtype}")
    k = dt.itemsize
    planes = np.frombuffer(raw, dtype=np.uint8).reshape(k, -1)
    u = planes[0].astype(_UINT[k])
    for i in range(1, k):
        u |= planes[i].astype(_UINT[k]) << (8 * i)
    return u.view(dt).reshape(tuple(shape))
