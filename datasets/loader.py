"""Reading samples back for training: a map-style dataset with random access and a streaming iterable.

Both return ``(image, labels)``: the image as stored (NumPy; ``uint16`` DN from a physical sensor, ``uint8`` in the
``paper-basilisk`` mode, ``float32`` e-/s with no sensor; ``(H, W)``, or ``(H, W, 3)`` RGB for a colour Basilisk
render) and a dict of the requested label columns. Random access reads one Parquet row group (16-32 samples) and
keeps the last few decoded in memory, so nearby indices are cheap. Files are opened lazily in each process, so the
objects can be handed to ``torch.utils.data.DataLoader`` workers.

What is read is what the manifest lists: a missing shard is an error (or, with ``allow_missing=True``, a warning
with the count), a shard-named file the manifest does not list is ignored with a warning, and every page's
checksum is verified as it is read; a failure names the file and the samples (:class:`ShardError`).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .shards import ShardReader, dataset_shards

DEFAULT_LABELS = ("sample_id", "center_x_px", "center_y_px", "radius_px", "valid", "range_km", "phase_deg")


class _Index:
    """Global sample order -> (shard file, row group, row in group), from the manifest's shards."""

    def __init__(self, directory: Path, allow_missing: bool = False):
        self.directory = Path(directory)
        self.shards = dataset_shards(self.directory, allow_missing=allow_missing)
        self.locations = []
        for fi, reader in enumerate(self.shards.readers()):
            for rg, n in enumerate(reader.group_rows):
                self.locations.extend((fi, rg, r) for r in range(n))


class _OpenFiles:
    """At most ``limit`` open shards (least recently used closed first): a dataset may have thousands."""

    def __init__(self, index: _Index, limit: int = 16):
        self.index, self.limit, self.open = index, limit, OrderedDict()

    def get(self, fi: int) -> ShardReader:
        reader = self.open.get(fi)
        if reader is None:
            reader = self.open[fi] = self.index.shards.open(fi)
            while len(self.open) > self.limit:
                self.open.popitem(last=False)[1].close()
        else:
            self.open.move_to_end(fi)
        return reader


class ShardDataset:
    """Map-style dataset over a dataset directory: ``ds[i] -> (image, labels)``."""

    def __init__(
        self, directory, labels=DEFAULT_LABELS, cache_row_groups: int = 4, transform=None, allow_missing: bool = False
    ):
        self.index = _Index(directory, allow_missing)
        self.labels = tuple(labels)
        self.columns = list(dict.fromkeys(["image", "image_shape", "image_dtype", "sample_id", *self.labels]))
        self.cache_size = cache_row_groups
        self.transform = transform
        self._pid = None

    def __len__(self) -> int:
        return len(self.index.locations)

    def _group(self, fi: int, rg: int):
        if self._pid != os.getpid():  # a new process (DataLoader worker): fresh handles and cache
            self._pid, self._files, self._cache = os.getpid(), _OpenFiles(self.index), OrderedDict()
        key = (fi, rg)
        table = self._cache.get(key)
        if table is None:
            table = self._files.get(fi).read(rg, columns=self.columns)
            self._cache[key] = table
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return table

    def __getitem__(self, i: int):
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range (0..{len(self) - 1})")
        fi, rg, r = self.index.locations[i]
        row = self._group(fi, rg).slice(r, 1).to_pylist()[0]
        image = self._files.get(fi).decode(row)
        labels = {k: row[k] for k in self.labels}
        if self.transform is not None:
            return self.transform(image, labels)
        return image, labels


def iterable(
    directory, labels=DEFAULT_LABELS, shuffle: bool = False, seed: int = 0, transform=None, allow_missing: bool = False
):
    """A ``torch.utils.data.IterableDataset`` streaming whole row groups; DataLoader workers split the row groups.

    With ``shuffle``, the row-group order and the rows within each group are permuted (seeded by ``seed`` and
    the epoch counter ``set_epoch``).
    """
    import torch.utils.data as tud

    index = _Index(directory, allow_missing)
    groups = sorted({(fi, rg) for fi, rg, _ in index.locations})
    columns = list(dict.fromkeys(["image", "image_shape", "image_dtype", "sample_id", *labels]))

    class ShardIterable(tud.IterableDataset):
        def __init__(self):
            super().__init__()
            self.epoch = 0

        def set_epoch(self, epoch: int) -> None:
            self.epoch = int(epoch)

        def __iter__(self):
            info = tud.get_worker_info()
            order = list(groups)
            rng = np.random.default_rng([seed, self.epoch])
            if shuffle:
                rng.shuffle(order)
            if info is not None:
                order = order[info.id :: info.num_workers]
            files = _OpenFiles(index)
            for fi, rg in order:
                reader = files.get(fi)
                rows = reader.read(rg, columns=columns).to_pylist()
                if shuffle:
                    rows = [rows[k] for k in rng.permutation(len(rows))]
                for row in rows:
                    image = reader.decode(row)
                    lab = {k: row[k] for k in labels}
                    yield transform(image, lab) if transform is not None else (image, lab)

        def __len__(self):
            return len(index.locations)

    return ShardIterable()
