"""Streaming a ``tubenerf-trainset/1`` folder (:mod:`tubenerf_flow.policy.dataset`) into training:
:class:`ShardDataset`, a torch ``IterableDataset`` with fast batched numpy reads, and :func:`to_torch`."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterator, Literal

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from tubenerf_flow.policy.dataset import FIELDS, SPLITS, Batch, TrainsetFormatError, load_shard, read_index, split_mask


class ShardDataset(IterableDataset):
    """Stream a ``tubenerf-trainset/1`` folder, holding at most ``shards_in_memory`` shards at once.

    Iterating yields single samples (dicts of numpy arrays, keys of the module table); use
    :meth:`batches` for fast batched numpy reads (what ``train`` uses). Call :meth:`set_epoch`
    before each epoch: the order depends only on ``(seed, epoch)``. Under a multi-worker
    ``DataLoader`` each worker streams a disjoint subset of the shards.
    """

    def __init__(self, folder: str | Path, split: Literal["train", "val", "all"] = "train", val_every: int = 10,
                 seed: int = 0, shuffle: bool = True, shards_in_memory: int = 2,
                 load_fn: Callable[[Path, str], Batch] | None = None):
        if split not in SPLITS:
            raise TrainsetFormatError(f"split={split!r}: use one of {SPLITS}")
        if val_every < 0:
            raise TrainsetFormatError(f"val_every={val_every!r}: must be >= 0 (0: no validation split)")
        if shards_in_memory < 1:
            raise TrainsetFormatError(f"shards_in_memory={shards_in_memory!r}: must be >= 1")
        self.index = read_index(folder)
        self.split, self.val_every, self.seed = split, int(val_every), int(seed)
        self.shuffle, self.shards_in_memory = bool(shuffle), int(shards_in_memory)
        self.epoch = 0
        self._load_fn = load_fn
        self.peak_resident_shards = 0
        """Largest number of shards this process held at once while iterating (instrumentation)."""
        self._counts: int | None = None

    @property
    def image_hw(self) -> tuple[int, int]:
        return self.index.image_hw

    @property
    def horizon(self) -> int:
        return self.index.horizon

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        """Samples in this split (reads only the ``step`` arrays, once)."""
        if self._counts is None:
            total = 0
            for f, _ in self.index.shards:
                with np.load(self.index.folder / f, allow_pickle=False) as z:
                    total += int(split_mask(z["step"], self.split, self.val_every).sum())
            self._counts = total
        return self._counts

    def _load(self, file: str) -> Batch:
        if self._load_fn is not None:
            return self._load_fn(self.index.folder, file)
        return load_shard(self.index.folder, file, self.index)

    def _shard_order(self) -> list[int]:
        order = np.arange(len(self.index.shards))
        rng = np.random.default_rng([self.seed, self.epoch])
        if self.shuffle:
            order = rng.permutation(order)
        info = get_worker_info()
        if info is not None:
            order = order[info.id::info.num_workers]
        return [int(i) for i in order]

    def _groups(self) -> Iterator[tuple[list[Batch], np.ndarray, np.ndarray]]:
        """Per group of resident shards: (shards, shard id per row, row per row), rows in yield order."""
        order = self._shard_order()
        rng = np.random.default_rng([self.seed, self.epoch, 1])
        resident = 0
        for g in range(0, len(order), self.shards_in_memory):
            shards: list[Batch] = []
            for i in order[g:g + self.shards_in_memory]:
                shards.append(self._load(self.index.shards[i][0]))
                resident += 1
                self.peak_resident_shards = max(self.peak_resident_shards, resident)
            rows = [np.flatnonzero(split_mask(s["step"], self.split, self.val_every)) for s in shards]
            sid_all = np.concatenate([np.full(len(r), j) for j, r in enumerate(rows)])
            rows_all = np.concatenate(rows)
            if self.shuffle:
                p = rng.permutation(len(rows_all))
                sid_all, rows_all = sid_all[p], rows_all[p]
            yield shards, sid_all, rows_all
            resident -= len(shards)
            shards.clear()  # the consumer holds the same list: release the arrays before the next load

    def __iter__(self) -> Iterator[Batch]:
        for shards, sid, rows in self._groups():
            for j, r in zip(sid.tolist(), rows.tolist()):
                yield {k: shards[j][k][r].copy() for k in FIELDS}  # a copy, not a view pinning the shard

    def batches(self, batch_size: int, drop_last: bool = False) -> Iterator[Batch]:
        """Batches (dicts of numpy arrays with a leading batch axis) in the epoch's order.

        Batches never straddle a group of resident shards, so the last batch of each group may be
        short; ``drop_last`` drops those short ones.
        """
        if batch_size < 1:
            raise TrainsetFormatError(f"batch_size={batch_size!r}: must be >= 1")
        for shards, sid, rows in self._groups():
            for b in range(0, len(rows), batch_size):
                s, r = sid[b:b + batch_size], rows[b:b + batch_size]
                if drop_last and len(r) < batch_size:
                    continue
                parts = [(j, r[s == j]) for j in range(len(shards)) if np.any(s == j)]
                yield {k: np.concatenate([shards[j][k][rr] for j, rr in parts]) for k in FIELDS}


def to_torch(batch: Batch, device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """A numpy batch as tensors on ``device`` (images stay uint8 (B,H,W,3); the rest float32/int)."""
    non_blocking = torch.device(device).type == "cuda"
    out = {}
    for k, v in batch.items():
        t = torch.from_numpy(np.ascontiguousarray(v))
        if non_blocking:
            t = t.pin_memory()
        out[k] = t.to(device, non_blocking=non_blocking)
    return out
