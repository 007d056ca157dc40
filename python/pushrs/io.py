"""Opening datasets in any of their forms: one file, a sharded folder, or a tracking log.

`open_dataset` reads a dataset file (`pushrs.data.Dataset.load`) or a sharded dataset folder
(`pushrs.shards.open_sharded`); `from_log` imports a tracking log (`pushrs.logs.from_log`). This
module sits above `data`, `shards` and `logs`, so that none of them imports another upward, and
binds the two names that `pushrs.data` keeps for its callers, `Dataset.open` and `from_log`
(the package imports this module, so they are there whenever `pushrs.data` is).
"""

from __future__ import annotations

import os

from pushrs import data
from pushrs.data import Dataset
from pushrs.errors import DatasetFormatError
from pushrs.logs import from_log
from pushrs.shards import MANIFEST, open_sharded

__all__ = ["from_log", "open_dataset"]


def open_dataset(path: str | os.PathLike[str]) -> Dataset:
    """Read a dataset file (as `Dataset.load`) or a sharded dataset folder, lazily.

    A folder written by `pushrs.sim.collect(..., out=DIR)` gives a `pushrs.shards.
    ShardedDataset`: its trials in collection order, each shard's poses loaded only when
    asked for (docs/data-format.md, "Sharded datasets").

    Raises:
        FileNotFoundError: if `path` does not exist.
        DatasetFormatError: for a file or folder that is not a pushrs dataset, or is damaged.
    """
    if os.path.isdir(path):
        if not os.path.isfile(os.path.join(path, MANIFEST)):
            raise DatasetFormatError(f"{os.fspath(path)!r} is a folder without {MANIFEST}, "
                                     "not a sharded pushrs dataset")
        return open_sharded(path)
    return Dataset.load(path)


Dataset.open = staticmethod(open_dataset)
data.from_log = from_log
