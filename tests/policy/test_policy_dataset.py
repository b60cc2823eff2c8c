import json
import weakref

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from tubenerf_flow.policy.dataset import FIELDS, ShardWriter, TrainsetFormatError, load_shard, read_index
from tubenerf_flow.policy.loader import ShardDataset

from squares import HORIZON, HW, square_samples, write_square_set


def _write(folder, n=23, shard_size=5, batches=(7, 16)):
    rng = np.random.default_rng(3)
    added = []
    with ShardWriter(folder, shard_size, HW, HORIZON, meta={"k": 1}) as wr:
        start = 0
        for b in batches:
            s = square_samples(b, rng)
            s.update(source=np.full(b, 2, np.uint8), step=np.arange(start, start + b), demo=7)
            wr.add(**s)
            added.append(s)
            start += b
    return {k: np.concatenate([np.broadcast_to(a[k], (len(a["step"]),) + np.shape(a[k])[1:]) for a in added])
            for k in FIELDS}


def test_round_trip_in_order(tmp_path):
    ref = _write(tmp_path / "s")
    idx = json.loads((tmp_path / "s" / "index.json").read_text())
    assert idx["format"] == "tubenerf-trainset/1" and idx["n"] == 23 and idx["image_hw"] == list(HW)
    assert idx["horizon"] == HORIZON and [s["n"] for s in idx["shards"]] == [5, 5, 5, 5, 3]
    assert idx["meta"] == {"k": 1}
    shard = load_shard(tmp_path / "s", "shard-00000.npz")
    assert shard["images"].dtype == np.uint8 and shard["x_des"].dtype == np.float32
    assert shard["step"].dtype == np.int32 and shard["source"].dtype == np.uint8
    ds = ShardDataset(tmp_path / "s", split="all", shuffle=False)
    got = list(ds)
    assert len(got) == len(ds) == 23
    for k in FIELDS:
        np.testing.assert_array_equal(np.stack([g[k] for g in got]), ref[k].astype(shard[k].dtype))
    assert set(np.unique(ref["demo"])) == {7}


def test_index_written_last_and_bad_input_rejected(tmp_path):
    rng = np.random.default_rng(0)
    wr = ShardWriter(tmp_path / "s", 4, HW, HORIZON)
    s = square_samples(6, rng)
    wr.add(**s, source=0, step=np.arange(6), demo=0)
    assert (tmp_path / "s" / "shard-00000.npz").exists()
    with pytest.raises(TrainsetFormatError, match="index.json"):
        read_index(tmp_path / "s")  # unfinished: no index yet
    with pytest.raises(TrainsetFormatError, match="x_des shape"):
        wr.add(**{**s, "x_des": s["x_des"][:, :2]}, source=0, step=np.arange(6), demo=0)
    with pytest.raises(TrainsetFormatError, match="uint8"):
        wr.add(**{**s, "images": s["images"].astype(np.float32)}, source=0, step=np.arange(6), demo=0)
    with pytest.raises(TrainsetFormatError, match="source"):
        wr.add(**s, source=5, step=np.arange(6), demo=0)
    with pytest.raises(TrainsetFormatError, match="NaN"):
        wr.add(**{**s, "u": np.full_like(s["u"], np.nan)}, source=0, step=np.arange(6), demo=0)
    wr.close()
    assert read_index(tmp_path / "s").n == 6
    with pytest.raises(TrainsetFormatError, match="already holds"):
        ShardWriter(tmp_path / "s", 4, HW, HORIZON)


def test_stream_every_sample_once_with_at_most_two_shards_resident(tmp_path):
    folder = write_square_set(tmp_path / "s", n=230, shard_size=20, batch=33)  # 12 shards
    live: set[str] = set()
    peak = [0]

    def tracked_load(folder, file):
        arrays = load_shard(folder, file)
        live.add(file)
        peak[0] = max(peak[0], len(live))
        weakref.finalize(arrays["images"], live.discard, file)
        return arrays

    seen = {}
    for split in ("train", "val"):
        ds = ShardDataset(folder, split, val_every=4, seed=1, load_fn=tracked_load)
        for epoch in range(2):
            ds.set_epoch(epoch)
            steps = [int(s["step"]) for s in ds]
            assert len(steps) == len(set(steps)) == len(ds)
            seen[split, epoch] = steps
            steps_b = np.concatenate([b["step"] for b in ds.batches(7)])
            assert sorted(steps_b.tolist()) == sorted(steps)
        assert ds.peak_resident_shards <= 2
    assert peak[0] == 2, "the loader must release a group of shards before loading the next"
    assert sorted(seen["train", 0] + seen["val", 0]) == list(range(230))
    assert all(s % 4 == 0 for s in seen["val", 0]) and not any(s % 4 == 0 for s in seen["train", 0])
    assert seen["train", 0] != seen["train", 1]  # reshuffled per epoch


def test_order_deterministic_per_seed_and_epoch(tmp_path):
    folder = write_square_set(tmp_path / "s", n=120, shard_size=25)

    def order(seed, epoch):
        ds = ShardDataset(folder, "all", seed=seed)
        ds.set_epoch(epoch)
        return [int(s["step"]) for s in ds]

    assert order(5, 3) == order(5, 3)
    assert order(5, 3) != order(6, 3)
    assert order(5, 3) != order(5, 4)
    assert order(5, 3) != sorted(order(5, 3))


def test_dataloader_workers_split_the_shards(tmp_path):
    folder = write_square_set(tmp_path / "s", n=100, shard_size=10)
    ds = ShardDataset(folder, "all", seed=0)
    loader = DataLoader(ds, batch_size=16, num_workers=2)
    steps = torch.cat([b["step"] for b in loader]).tolist()
    assert sorted(steps) == list(range(100))
