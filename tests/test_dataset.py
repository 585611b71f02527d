"""Data sets that are wrong but well-formed: checksums, label checks, the pair count, and training on them."""

import argparse
import hashlib
import json
import os
import shutil

import numpy as np
import pytest

from warp_etaik.apps.dataset import build_dataset
from warp_etaik.apps.dataset_files import load_dataset, load_rank_set

QUIET = dict(progress=False)
KW = dict(pairs=64, labels="closed_form", shard_size=32, rank_starts=4, rank_goals=3, **QUIET)


@pytest.fixture(scope="module")
def small(ur5_iiwa, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("ds") / "set")
    build_dataset(ur5_iiwa, out, **KW)
    return out


def _copy(src, tmp_path, name="set"):
    dst = str(tmp_path / name)
    shutil.copytree(src, dst)
    return dst


def _meta(folder):
    with open(os.path.join(folder, "meta.json")) as f:
        return json.load(f)


def _write_meta(folder, meta):
    with open(os.path.join(folder, "meta.json"), "w") as f:
        json.dump(meta, f)


def _sha(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def test_meta_keeps_a_checksum_per_file(small):
    meta = _meta(small)
    for key, info in meta["shards"].items():
        assert info["sha256"] == _sha(os.path.join(small, f"shard-{key}.npz"))
    assert meta["rank_set"]["sha256"] == _sha(os.path.join(small, "rank.npz"))


def test_nan_labels_are_refused_by_readers_and_regenerated(ur5_iiwa, small, tmp_path):
    """A shard rewritten with NaN labels is refused, even with a matching checksum in meta.json, and a resumed
    build regenerates it."""
    out = _copy(small, tmp_path)
    path = os.path.join(out, "shard-00001.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["t"] = data["t"].copy()
    data["t"][3] = np.nan
    np.savez(path, **data)
    with pytest.raises(ValueError, match="shard-00001.npz does not match its checksum"):
        load_dataset(out)
    meta = _meta(out)
    meta["shards"]["00001"]["sha256"] = _sha(path)  # the checksum updated by hand too: the content check refuses
    _write_meta(out, meta)
    with pytest.raises(ValueError, match=r"shard-00001.npz: 1 times t are not finite or negative \(first at row 3"):
        load_dataset(out)
    build_dataset(ur5_iiwa, out, **KW)
    for got, want in zip(load_dataset(out)[:3], load_dataset(small)[:3], strict=True):
        np.testing.assert_array_equal(got, want)


def test_configurations_outside_the_limits_are_refused(small, tmp_path):
    out = _copy(small, tmp_path)
    path = os.path.join(out, "rank.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["goals"] = data["goals"] + np.float32(10.0)
    np.savez(path, **data)
    meta = _meta(out)
    meta["rank_set"]["sha256"] = _sha(path)
    _write_meta(out, meta)
    with pytest.raises(ValueError, match="rank.npz: .* rows of goals are not finite or outside the joint limits"):
        load_rank_set(out)


def test_a_copy_of_another_shard_is_refused_and_regenerated(ur5_iiwa, small, tmp_path, capsys):
    out = _copy(small, tmp_path)
    shutil.copyfile(os.path.join(out, "shard-00000.npz"), os.path.join(out, "shard-00001.npz"))
    with pytest.raises(ValueError, match="shard-00001.npz does not match its checksum"):
        load_dataset(out)
    build_dataset(ur5_iiwa, out, **KW)
    assert "shard-00001.npz: it does not match its checksum in meta.json; regenerating it" in capsys.readouterr().err
    q0, q1, _, _ = load_dataset(out)
    assert len(np.unique(np.concatenate([q0, q1], axis=1), axis=0)) == 64
    # a copy that meta.json does not list (a kill between the shard and the meta write): its pairs are checked
    out2 = _copy(small, tmp_path, "set2")
    shutil.copyfile(os.path.join(out2, "shard-00000.npz"), os.path.join(out2, "shard-00001.npz"))
    meta = _meta(out2)
    del meta["shards"]["00001"]
    meta["complete"] = False
    _write_meta(out2, meta)
    build_dataset(ur5_iiwa, out2, **KW)
    assert "its pairs are not those of shard 1 of this seed" in capsys.readouterr().err
    for got, want in zip(load_dataset(out2)[:3], load_dataset(small)[:3], strict=True):
        np.testing.assert_array_equal(got, want)


def test_the_pair_count_is_part_of_the_set(ur5_iiwa, small, tmp_path):
    """Another --pairs is refused in both directions, naming both counts; --grow extends a set and keeps every
    pair it holds, the same pairs a set built at that size from the start holds."""
    out = _copy(small, tmp_path)
    for pairs, match in ((32, "never cut down"), (80, "add --grow")):
        with pytest.raises(ValueError, match=f"holds a data set of 64 pairs.*--pairs {pairs}.*{match}"):
            build_dataset(ur5_iiwa, out, **(KW | dict(pairs=pairs)))
    assert _meta(out)["pairs"] == 64
    meta = build_dataset(ur5_iiwa, out, **(KW | dict(pairs=80)), grow=True)
    assert meta["complete"] and meta["pairs_done"] == 80
    q0, q1, t, _ = load_dataset(out)
    a0, a1, at, _ = load_dataset(small)
    np.testing.assert_array_equal(q0[:64], a0)
    np.testing.assert_array_equal(t[:64], at)
    ref = str(tmp_path / "ref")
    build_dataset(ur5_iiwa, ref, **(KW | dict(pairs=80)))
    for got, want in zip((q0, q1, t), load_dataset(ref)[:3], strict=True):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="holds a data set of 80 pairs"):  # the original command: refused, saying so
        build_dataset(ur5_iiwa, out, **KW)


def test_training_refuses_non_finite_data_and_writes_no_model(small, tmp_path):
    from dataclasses import replace

    from warp_etaik.apps.train import TrainConfig, train_model
    from warp_etaik.apps.train_cli import add_train_arguments, run_train

    q0, q1, t, _ = load_dataset(small)
    cfg = TrainConfig(epochs=2, batch_size=16, width=8, depth=1)
    for arr in ("q0", "t"):
        bad = {"q0": q0.copy(), "q1": q1, "t": t.copy()}
        bad[arr][5] = np.inf
        with pytest.raises(ValueError, match=f"rows of {arr} are .*refusing to train"):
            train_model(bad["q0"], bad["q1"], bad["t"], signature=None, config=cfg, device="cpu", log=None)
    with pytest.raises(ValueError, match="negative"):
        train_model(q0, q1, -t, signature=None, config=cfg, device="cpu", log=None)
    # a training that diverges (every validation loss inf) writes nothing
    out = str(tmp_path / "m.pt")
    with pytest.raises(ValueError, match="training diverged"):
        train_model(q0, q1, t, signature=None, config=replace(cfg, lr=1e30), device="cpu", log=None, out=out)
    assert not os.path.exists(out)
    # the CLI on a NaN-label shard: one error line, no checkpoint
    bad_set = _copy(small, tmp_path, "nan")
    path = os.path.join(bad_set, "shard-00000.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["t"] = np.full_like(data["t"], np.nan)
    np.savez(path, **data)
    parser = add_train_arguments(argparse.ArgumentParser())
    with pytest.raises(ValueError, match="shard-00000.npz"):
        run_train(parser.parse_args(["--data", bad_set, "--out", out, "--epochs", "1", "--device", "cpu", "--quiet"]))
    assert not os.path.exists(out)


def test_train_counts_epochs_from_one_and_warns_on_a_poor_ranker(small, tmp_path, capsys):
    from warp_etaik.apps.time_metrics import ranking_warning
    from warp_etaik.apps.train_cli import add_train_arguments, run_train

    parser = add_train_arguments(argparse.ArgumentParser())
    out = str(tmp_path / "m.pt")
    assert run_train(parser.parse_args(["--data", small, "--out", out, "--epochs", "3", "--batch-size", "16",
                                        "--width", "8", "--depth", "1", "--patience", "10", "--device", "cpu",
                                        "--quiet"])) == 0
    from warp_etaik._src.time.time_model import TimeModel

    info = TimeModel.load(out).training_info
    text = capsys.readouterr().out
    assert f"best epoch {info['best_epoch'] + 1} of 3" in text
    assert ranking_warning({"model": {"rank_acc": 0.6}, "distance": {"rank_acc": 0.8}}).startswith(
        "the model ranks held-out goals worse than the distance surrogate")
    assert ranking_warning({"model": {"rank_acc": 0.9}, "distance": {"rank_acc": 0.8}}) is None


def test_dataset_cli_announces_the_ranking_set(ur5_iiwa, tmp_path, capsys):
    from warp_etaik.apps.cli import main

    out = str(tmp_path / "cli")
    assert main(["dataset", "--system", "ur5_iiwa", "--pairs", "16", "--labels", "closed_form", "--shard-size", "16",
                 "--rank-starts", "2", "--rank-goals", "2", "--out", out, "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "ranking set: labelling 2 held-out starts x 2 goals (4 pairs)" in text
    assert main(["dataset", "--system", "ur5_iiwa", "--pairs", "16", "--labels", "closed_form", "--shard-size", "16",
                 "--rank-starts", "2", "--rank-goals", "2", "--out", out + "-quiet", "--quiet"]) == 0
    assert "ranking set: labelling" not in capsys.readouterr().out
