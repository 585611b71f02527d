"""Data sets, the learned time model, its trainer and its Warp bridge (CPU, about a minute)."""

from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import types

import numpy as np
import pytest
import torch
import warp as wp

from warp_etaik._src.time.mlp_term import TimeTermMLP
from warp_etaik._src.time.signature import system_signature
from warp_etaik._src.time.time_model import TimeModel
from warp_etaik._src.time.timing import execution_time
from warp_etaik.apps.dataset import LABELERS, build_dataset, register_labeler
from warp_etaik.apps.dataset_files import load_dataset, load_rank_set
from warp_etaik.apps.pair_sampling import sample_pairs
from warp_etaik.apps.time_metrics import evaluate_predictors, format_metrics, ranking_accuracy
from warp_etaik.apps.train import TrainConfig, run_sweep, signature_from_meta, train_model
from warp_etaik.apps.train_cli import add_train_arguments, run_train

QUIET = dict(progress=False)


def _unique_pairs(q0, q1) -> int:
    return len(np.unique(np.concatenate([q0, q1], axis=1), axis=0))


# ---------------------------------------------------------------------------
# shared data sets (built once per module)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cf_data(ur5_iiwa, tmp_path_factory):
    """6,000 closed-form pairs with a same-start ranking set of 60 x 8."""
    out = str(tmp_path_factory.mktemp("cf"))
    build_dataset(ur5_iiwa, out, pairs=6000, labels="closed_form", shard_size=2048, seed=3, rank_starts=60,
                  rank_goals=8, **QUIET)
    return out


@pytest.fixture(scope="module")
def toppra_data(ur5_iiwa, tmp_path_factory):
    """A small TOPP-RA set: 240 pairs and a 24 x 6 ranking set."""
    out = str(tmp_path_factory.mktemp("toppra"))
    build_dataset(ur5_iiwa, out, pairs=240, labels="toppra", shard_size=120, seed=5, workers=2, rank_starts=24,
                  rank_goals=6, **QUIET)
    return out


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Small MLPs train faster, and far more steadily on a busy machine, on one thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained(cf_data):
    q0, q1, t, meta = load_dataset(cf_data)
    cfg = TrainConfig(epochs=40, batch_size=256, lr=5e-3, width=128, depth=3, patience=40, seed=0)
    info = {"labels": meta["labels"]}
    model = train_model(q0, q1, t, signature=signature_from_meta(meta), config=cfg, device="cpu",
                        training_info=info, log=None)
    return model, meta


# ---------------------------------------------------------------------------
# data sets
# ---------------------------------------------------------------------------


def test_shards_round_trip(ur5_iiwa, cf_data):
    q0, q1, t, meta = load_dataset(cf_data)
    assert q0.shape == q1.shape == (6000, ur5_iiwa.dof) and t.shape == (6000,)
    assert q0.dtype == np.float32 and q1.dtype == np.float32 and t.dtype == np.float64
    assert [s["count"] for _, s in sorted(meta["shards"].items())] == [2048, 2048, 1904]
    assert meta["complete"] and meta["pairs_done"] == 6000 and meta["system"] == ur5_iiwa.fingerprint()
    assert meta["labels"]["method"] == "closed_form" and meta["seed"] == 3 and meta["shard_size"] == 2048
    assert set(meta["limits"]) == {"lower", "upper", "velocity", "acceleration", "jerk"}
    assert "numpy" in meta["versions"] and "warp" in meta["versions"]
    # labels are the closed form of exactly the stored (float32) pairs; both ends collision-free
    np.testing.assert_allclose(t, execution_time(ur5_iiwa, q0, q1, method="closed_form"), rtol=1e-12)
    assert np.all(ur5_iiwa.min_distance(q0) >= 0.0) and np.all(ur5_iiwa.min_distance(q1) >= 0.0)
    assert np.all(ur5_iiwa.within_limits(q0)) and np.all(ur5_iiwa.within_limits(q1))
    assert _unique_pairs(q0, q1) == 6000
    # shard 2 is a pure function of (seed, shard, shard_size)
    a, b = sample_pairs(ur5_iiwa, 1904, seed=3, shard=2, shard_size=2048)
    np.testing.assert_array_equal(a.astype(np.float32), q0[4096:])
    np.testing.assert_array_equal(b.astype(np.float32), q1[4096:])
    starts, goals, tg = load_rank_set(cf_data)
    assert starts.shape == (60, ur5_iiwa.dof) and goals.shape == (60, 8, ur5_iiwa.dof) and tg.shape == (60, 8)
    assert not any(f.endswith(".tmp") for f in os.listdir(cf_data))


def test_toppra_labels_cross_checked(ur5_iiwa, toppra_data):
    q0, q1, t, meta = load_dataset(toppra_data)
    assert len(t) == 240 and meta["labels"]["method"] == "toppra"
    chk = meta["cross_check"]
    assert chk["against"] == "closed_form" and chk["pairs"] == 200
    assert chk["mean_rel"] < 1e-3 and chk["max_rel"] < 1e-2
    assert meta["throughput"]["pairs_per_s"] > 0
    np.testing.assert_allclose(t, execution_time(ur5_iiwa, q0, q1, method="closed_form"), rtol=1e-2)


def test_interrupted_run_resumes_to_exactly_n_unique_pairs(ur5_iiwa, tmp_path):
    calls = {"n": 0}

    def flaky(system, q0, q1, workers):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt("simulated interruption")
        return execution_time(system, q0, q1, method="closed_form"), {"dmax": np.max(np.abs(q1 - q0), axis=1)}

    register_labeler("flaky_test", flaky, overwrite=True)
    try:
        out = str(tmp_path / "ds")
        with pytest.raises(KeyboardInterrupt):
            build_dataset(ur5_iiwa, out, pairs=700, labels="flaky_test", shard_size=300, rank_starts=0, **QUIET)
        assert sorted(f for f in os.listdir(out) if f.startswith("shard-")) == ["shard-00000.npz", "shard-00001.npz"]
        with pytest.raises(ValueError, match="incomplete"):
            load_dataset(out)
        calls["n"] = -100
        meta = build_dataset(ur5_iiwa, out, pairs=700, labels="flaky_test", shard_size=300, rank_starts=0, **QUIET)
        q0, q1, t, meta, extra = load_dataset(out, columns=True)
    finally:
        LABELERS.pop("flaky_test", None)
    assert meta["complete"] and len(t) == 700 and _unique_pairs(q0, q1) == 700
    np.testing.assert_allclose(extra["dmax"], np.max(np.abs(q1.astype(np.float64) - q0), axis=1))
    ref = str(tmp_path / "ref")
    build_dataset(ur5_iiwa, ref, pairs=700, labels="closed_form", shard_size=300, rank_starts=0, **QUIET)
    r0, r1, rt, _ = load_dataset(ref)
    np.testing.assert_array_equal(q0, r0)
    np.testing.assert_array_equal(q1, r1)
    np.testing.assert_array_equal(t, rt)


def test_damaged_files_are_named_and_regenerated(ur5_iiwa, tmp_path):
    """Bytes flipped inside a shard (its CRC, not its length, gives it away) or a truncated rank set: the readers
    raise a ValueError naming the file, and rerunning the build regenerates exactly the lost data."""
    kw = dict(pairs=600, labels="closed_form", shard_size=300, rank_starts=4, rank_goals=3, **QUIET)
    ref, out = str(tmp_path / "ref"), str(tmp_path / "out")
    build_dataset(ur5_iiwa, ref, **kw)
    shutil.copytree(ref, out)
    shard, rank = os.path.join(out, "shard-00001.npz"), os.path.join(out, "rank.npz")
    with open(shard, "r+b") as f:
        f.seek(os.path.getsize(shard) // 2)
        byte = f.read(1)
        f.seek(-1, os.SEEK_CUR)
        f.write(bytes([byte[0] ^ 0xFF]))
    with open(rank, "r+b") as f:
        f.truncate(os.path.getsize(rank) // 2)
    with pytest.raises(ValueError, match=r"shard-00001.npz is damaged .* rerun the `warp-etaik dataset` command"):
        load_dataset(out)
    with pytest.raises(ValueError, match=r"rank.npz is damaged"):
        load_rank_set(out)
    with pytest.warns(UserWarning, match="replacing an unreadable file"):
        build_dataset(ur5_iiwa, out, **kw)
    for got, want in zip(load_dataset(out)[:3], load_dataset(ref)[:3], strict=True):
        np.testing.assert_array_equal(got, want)
    for got, want in zip(load_rank_set(out), load_rank_set(ref), strict=True):
        np.testing.assert_array_equal(got, want)


def test_adopted_shard_is_cross_checked(ur5_iiwa, tmp_path):
    """A shard on disk that the meta file does not list (a kill between the two writes) is adopted on resume
    and cross-checked against the closed form like the others, so the summary counts every shard's pairs."""
    kw = dict(pairs=600, labels="closed_form", shard_size=300, rank_starts=0, check_pairs=40, **QUIET)
    ref, out = str(tmp_path / "ref"), str(tmp_path / "out")
    full = build_dataset(ur5_iiwa, ref, **kw)
    shutil.copytree(ref, out)
    meta_path = os.path.join(out, "meta.json")
    with open(meta_path) as f:
        meta = json.load(f)
    del meta["shards"]["00001"]
    meta["complete"] = False
    with open(meta_path, "w") as f:
        json.dump(meta, f)
    resumed = build_dataset(ur5_iiwa, out, **kw)
    assert full["cross_check"]["pairs"] == 40 and resumed["cross_check"]["pairs"] == 40
    assert resumed["shards"]["00001"]["cross_check"]["pairs"] == 20
    assert resumed["cross_check"]["max_rel"] < 1e-5  # closed-form labels against the closed form


def test_kill_9_and_resume(ur5_iiwa, tmp_path):
    """SIGKILL in the middle of a shard (the child's labeller stalls once 3 shards are on disk, so the kill
    point does not depend on the machine's speed), then a resume: the same 6,000 pairs as an unbroken run."""
    out, stalled = str(tmp_path / "killed"), str(tmp_path / "stalled")
    code = textwrap.dedent(f"""
        import dataclasses, os, time
        import warp as wp
        wp.config.quiet = True
        from warp_etaik import load_system
        from warp_etaik.apps import dataset
        real = dataset.LABELERS["closed_form"]
        def stall(system, q0, q1, workers):
            if sum(f.startswith("shard-") for f in os.listdir({out!r})) >= 3:
                open({stalled!r}, "w").close()
                time.sleep(600)
            return real.fn(system, q0, q1, workers)
        dataset.LABELERS["closed_form"] = dataclasses.replace(real, fn=stall)
        dataset.build_dataset(load_system("ur5_iiwa"), {out!r}, pairs=6000, labels="closed_form", shard_size=200,
                              rank_starts=0, progress=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 600
        while time.time() < deadline and proc.poll() is None and not os.path.exists(stalled):
            time.sleep(0.05)
        assert proc.poll() is None, f"the data-set run ended before it could be killed: {proc.stderr.read()[-2000:]}"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert sum(f.startswith("shard-") for f in os.listdir(out)) == 3
    build_dataset(ur5_iiwa, out, pairs=6000, labels="closed_form", shard_size=200, rank_starts=0, **QUIET)
    q0, q1, t, meta = load_dataset(out)
    assert len(t) == 6000 and _unique_pairs(q0, q1) == 6000 and len(meta["shards"]) == 30
    assert not any(f.endswith(".tmp") for f in os.listdir(out))
    a, b = sample_pairs(ur5_iiwa, 200, seed=0, shard=29, shard_size=200)
    np.testing.assert_array_equal(a.astype(np.float32), q0[-200:])
    np.testing.assert_array_equal(b.astype(np.float32), q1[-200:])


def test_resume_refuses_other_settings(ur5_iiwa, dual_franka, tmp_path):
    out = str(tmp_path / "ds")
    build_dataset(ur5_iiwa, out, pairs=64, labels="closed_form", shard_size=32, rank_starts=0, max_shards=1,
                  **QUIET)
    for kwargs, what in ((dict(system=ur5_iiwa, seed=1), "seed"), (dict(system=ur5_iiwa, labels="jerk"), "labels"),
                         (dict(system=dual_franka), "asks for 'dual_franka'"),
                         (dict(system=ur5_iiwa, shard_size=16), "shard size")):
        args = dict(pairs=64, labels="closed_form", shard_size=32, rank_starts=0, **QUIET) | kwargs
        with pytest.raises(ValueError, match=what):
            build_dataset(args.pop("system"), out, **args)
    for kwargs, what in ((dict(local_fraction=2.0), "local_fraction"), (dict(check_pairs=-1), "check_pairs")):
        with pytest.raises(ValueError, match=what):
            build_dataset(ur5_iiwa, out, pairs=64, labels="closed_form", shard_size=32, rank_starts=0, **QUIET,
                          **kwargs)
    with pytest.raises(ValueError, match="not a folder"):
        build_dataset(ur5_iiwa, os.path.join(out, "meta.json"), pairs=64, labels="closed_form", **QUIET)
    from warp_etaik.apps.dataset import _folder_lock
    from warp_etaik.apps.dataset_files import system_from_meta

    with _folder_lock(out), pytest.raises(ValueError, match="another run is writing"):
        build_dataset(ur5_iiwa, out, pairs=64, labels="closed_form", shard_size=32, rank_starts=0, **QUIET)
    meta = build_dataset(ur5_iiwa, out, pairs=64, labels="closed_form", shard_size=32, rank_starts=0, **QUIET)
    assert meta["complete"] and meta["pairs_done"] == 64 and meta["system_source"] == "ur5_iiwa"
    assert system_from_meta(meta).fingerprint() == ur5_iiwa.fingerprint()


def test_labeler_registry_checks(ur5_iiwa):
    with pytest.raises(ValueError, match="already registered"):
        register_labeler("toppra", lambda *a: None)
    with pytest.raises(ValueError, match="unknown label method"):
        build_dataset(ur5_iiwa, "/nonexistent", pairs=1, labels="nope")
    register_labeler("bad_test", lambda s, a, b, w: np.zeros(len(a) + 1), overwrite=True)
    try:
        q = ur5_iiwa.sample_configurations(4, seed=0)
        with pytest.raises(ValueError, match="returned 3 times for 2 pairs"):
            LABELERS["bad_test"](ur5_iiwa, q[:2], q[2:])
    finally:
        LABELERS.pop("bad_test", None)
    q = ur5_iiwa.sample_configurations(4, seed=0)
    res = LABELERS["jerk"](ur5_iiwa, q[:2], q[2:])
    assert res.t.shape == (2,) and np.all(res.t >= LABELERS["closed_form"](ur5_iiwa, q[:2], q[2:]).t)


# ---------------------------------------------------------------------------
# training and metrics
# ---------------------------------------------------------------------------


def test_training_learns_to_rank(trained, cf_data, toppra_data):
    model, meta = trained
    info = model.training_info
    hist = np.array(info["history"])
    assert hist.shape[0] == 40 and info["finished"]
    assert info["best_val_loss"] < 0.25 * hist[0, 2]  # validation loss went well down
    q0, q1, t, _ = load_dataset(cf_data)
    from warp_etaik.apps.train import split_indices

    _, va = split_indices(len(t), 0.1, 0)
    m = evaluate_predictors(model, meta, q0[va], q1[va], t[va], rank_set=load_rank_set(cf_data))
    assert m["ranking"]["kind"] == "same_start" and m["ranking"]["groups"] == 60
    assert m["model"]["spearman"] > 0.8 and m["model"]["rank_acc"] > 0.8, format_metrics(m)
    assert m["closed_form"]["mae_s"] < 1e-5  # these labels are the closed form: only the column's wiring
    assert m["distance"]["mae_s"] is None and 0.5 < m["distance"]["rank_acc"] < 1.0
    # ...and it ranks TOPP-RA-labelled held-out pairs of the same start just as well
    a0, a1, at, tmeta = load_dataset(toppra_data)
    mt = evaluate_predictors(model, tmeta, a0, a1, at, rank_set=load_rank_set(toppra_data))
    assert mt["model"]["spearman"] > 0.8 and mt["model"]["rank_acc"] > 0.8, format_metrics(mt)
    # the closed form against independent TOPP-RA labels: close, but not the labels themselves
    assert 1e-6 < mt["closed_form"]["mae_s"] < 0.01 and mt["closed_form"]["rank_acc"] > 0.95, format_metrics(mt)
    assert "MAE [s]" in format_metrics(mt)


def test_ranking_accuracy_definition():
    t = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 2.0]])
    assert ranking_accuracy(t, t) == 1.0
    assert ranking_accuracy(t, -t) == 0.0  # the tied label pair (2, 2) is skipped
    assert ranking_accuracy(t, np.zeros_like(t)) == 0.5


def test_train_cli_on_toppra_set(toppra_data, tmp_path, capsys):
    parser = add_train_arguments(argparse.ArgumentParser())
    out = str(tmp_path / "m.pt")
    argv = ["--data", toppra_data, "--out", out, "--epochs", "6", "--batch-size", "32", "--width", "32", "--depth",
            "2", "--device", "cpu", "--quiet"]
    assert run_train(parser.parse_args(argv)) == 0
    text = capsys.readouterr().out
    assert "closed form" in text and "Spearman" in text and "same start" in text
    model = TimeModel.load(out)
    assert set(model.metrics) >= {"model", "closed_form", "distance", "ranking", "val_pairs"}
    assert model.training_info["labels"]["method"] == "toppra" and not os.path.exists(out + ".state")
    hist = np.array(model.training_info["history"])
    assert hist[:, 2].min() < hist[0, 2]
    # --resume after the run finished: nothing to do, and the finished model is left as it is
    before = open(out, "rb").read()
    assert run_train(parser.parse_args([*argv, "--resume"])) == 0
    assert "nothing to resume" in capsys.readouterr().out and open(out, "rb").read() == before
    with pytest.raises(ValueError, match="finished model of another data set or configuration"):
        run_train(parser.parse_args([*argv, "--resume", "--epochs", "7"]))
    assert open(out, "rb").read() == before


def test_training_resume_matches_uninterrupted(tmp_path):
    rng = np.random.default_rng(0)
    q0, q1 = rng.uniform(-2, 2, (400, 3)), rng.uniform(-2, 2, (400, 3))
    t = np.max(np.abs(q1 - q0), axis=1) + 0.1
    cfg = TrainConfig(epochs=4, batch_size=64, width=16, depth=2, patience=10)
    full = train_model(q0, q1, t, signature=None, config=cfg, device="cpu", log=None)
    out, state = str(tmp_path / "m.pt"), str(tmp_path / "m.pt.state")

    def stop(epoch, *_):
        if epoch == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_model(q0, q1, t, signature=None, config=cfg, device="cpu", out=out, state_path=state,
                    on_epoch=stop, log=None)
    assert os.path.exists(state) and os.path.exists(out)
    before = torch.load(state, weights_only=True)["seconds"]
    resumed = train_model(q0, q1, t, signature=None, config=cfg, device="cpu", out=out, state_path=state,
                          resume=True, log=None)
    assert before > 0 and resumed.training_info["train_seconds"] >= round(before, 2)  # both segments counted
    np.testing.assert_allclose(np.array(resumed.training_info["history"]), np.array(full.training_info["history"]),
                               rtol=1e-5)
    with pytest.raises(ValueError, match=r"another data set or configuration \(differs: config, config.batch_size"):
        train_model(q0, q1, t, signature=None, config=TrainConfig(epochs=5, width=16, depth=2), device="cpu",
                    state_path=state, resume=True, log=None)
    # the same options and shapes on other labels: the state belongs to the first data set
    with pytest.raises(ValueError, match=r"differs: data_sha256\)"):
        train_model(q0, q1, t * 1.01, signature=None, config=cfg, device="cpu", state_path=state, resume=True,
                    log=None)
    with open(state, "r+b") as f:  # outside damage (atomic writes leave no half-written state)
        f.truncate(100)
    with pytest.raises(ValueError, match="is damaged .* delete it to start the training over"):
        train_model(q0, q1, t, signature=None, config=cfg, device="cpu", state_path=state, resume=True, log=None)


def test_sweep_picks_a_config():
    rng = np.random.default_rng(1)
    q0, q1 = rng.uniform(-2, 2, (300, 3)), rng.uniform(-2, 2, (300, 3))
    t = np.max(np.abs(q1 - q0), axis=1) + 0.1
    best, trials = run_sweep(q0, q1, t, signature=None, base=TrainConfig(epochs=7, batch_size=64), trials=3,
                             trial_epochs=2, device="cpu", log=None)
    assert len(trials) == 3 and best.epochs == 7
    done = [tr for tr in trials if tr["value"] is not None]
    top = min(done, key=lambda tr: tr["value"])["params"]  # the lowest validation loss, not merely one of the trials
    assert (best.width, best.depth, best.lr) == (top["width"], top["depth"], top["lr"])


# ---------------------------------------------------------------------------
# checkpoints
# ---------------------------------------------------------------------------


def test_checkpoint_round_trip(trained, ur5_iiwa, tmp_path):
    model, _ = trained
    model.metrics = {"model": {"spearman": 0.9}}
    path = str(tmp_path / "sub" / "model.pt")
    model.save(path)
    back = TimeModel.load(path, system=ur5_iiwa)
    q = ur5_iiwa.sample_configurations(20, seed=9)
    np.testing.assert_array_equal(back.predict(q[:10], q[10:]), model.predict(q[:10], q[10:]))
    np.testing.assert_array_equal(back.predict(q[0], q[10:]), model.predict(np.repeat(q[:1], 10, 0), q[10:]))
    assert back.metrics == model.metrics and back.training_info["config"] == model.training_info["config"]
    assert back.signature == system_signature(ur5_iiwa)
    assert (back.width, back.depth, back.activation) == (128, 3, "silu")
    assert [f for f in os.listdir(tmp_path / "sub")] == ["model.pt"]
    with open(path, "wb") as f:
        f.write(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read"):
        TimeModel.load(path)


def test_damaged_checkpoints_and_bad_inputs_are_refused(ur5_iiwa, tmp_path):
    from warp_etaik import Solver
    from warp_etaik._src.core.devices import torch_device as _resolve_device

    model = TimeModel.for_system(ur5_iiwa, width=16, depth=2)
    ckpt = model.checkpoint()
    for name, change, match in (("noarch", lambda c: c.pop("arch"), "no 'arch'"),
                                ("width", lambda c: c["arch"].update(width=32), "do not fit its architecture"),
                                ("nokeys", lambda c: c["state_dict"].pop("out.weight"), "do not fit"),
                                ("nan", lambda c: c["state_dict"]["out.bias"].fill_(float("nan")), "non-finite")):
        bad = copy.deepcopy(ckpt)
        change(bad)
        path = str(tmp_path / f"{name}.pt")
        torch.save(bad, path)
        with pytest.raises(ValueError, match=match):
            TimeModel.load(path)
    q = ur5_iiwa.sample_configurations(2, seed=3)
    with pytest.raises(ValueError, match="q0 contains NaN"):
        model.predict(q * np.nan, q)
    with pytest.raises(FileNotFoundError, match="nor a bundled model"):
        TimeModel.load("ur5_iiwa-nothing")
    bundled = TimeModel.load("ur5_iiwa-toppra", system=ur5_iiwa)  # a bundled model by name
    assert bundled.signature["name"] == "ur5_iiwa"
    term = Solver(ur5_iiwa, objective="mlp", time_model="ur5_iiwa-toppra", num_seeds=2, device="cpu").time_term
    qa, qb = ur5_iiwa.sample_configurations(3, seed=4), ur5_iiwa.sample_configurations(3, seed=5)
    np.testing.assert_allclose(term.model.predict(qa, qb), bundled.predict(qa, qb), rtol=1e-6)  # the same network
    if not torch.cuda.is_available():
        path = str(tmp_path / "ok.pt")
        model.save(path)
        with pytest.raises(ValueError, match="not available"):
            TimeModel.load(path, device="cuda:0")
        with pytest.raises(ValueError, match="torch device 'cuda:1' is not available"):
            _resolve_device("cuda:1")
    with pytest.raises(ValueError, match="unknown torch device 'gpu0'"):
        _resolve_device("gpu0")


def test_checkpoint_for_another_system_is_refused(dual_franka, ur5_iiwa, tmp_path):
    path = str(tmp_path / "franka.pt")
    TimeModel.for_system(dual_franka, width=16, depth=2).save(path)
    TimeModel.load(path, system=dual_franka)
    with pytest.raises(ValueError, match=r"checkpoint for system 'dual_franka' \(14 DoF\).*"
                                         r"this system 'ur5_iiwa' \(13 DoF\).*DoF \(14 vs 13\)"):
        TimeModel.load(path, system=ur5_iiwa)
    model = TimeModel.load(path)
    with pytest.raises(ValueError, match="ur5_iiwa"):
        TimeTermMLP(model).prepare(ur5_iiwa, "cpu")
    from warp_etaik import Solver

    with pytest.raises(ValueError, match="dual_franka"):
        Solver(ur5_iiwa, objective="mlp", time_model=model, num_seeds=2)


def test_limits_and_collision_model_are_checked(ur5_iiwa):
    model = TimeModel.for_system(ur5_iiwa, width=8, depth=1)

    def variant(**over):
        fp = dict(ur5_iiwa.fingerprint(), **over.pop("fp", {}))
        ns = dict(name="ur5_iiwa", dof=ur5_iiwa.dof, velocity_limits=ur5_iiwa.velocity_limits,
                  acceleration_limits=ur5_iiwa.acceleration_limits, jerk_limits=ur5_iiwa.jerk_limits,
                  fingerprint=lambda: fp)
        return types.SimpleNamespace(**(ns | over))

    with pytest.raises(ValueError, match="velocity limits"):
        model.check_system(variant(velocity_limits=ur5_iiwa.velocity_limits * 0.5))
    other_cell = variant(fp={"hash": "0123456789abcdef"})
    with pytest.raises(ValueError, match="collision model"):  # unknown labels: strict
        model.check_system(other_cell)
    model.training_info = {"labels": {"method": "toppra", "collision_aware": False}}
    model.check_system(other_cell)  # straight-line labels do not depend on obstacles


# ---------------------------------------------------------------------------
# the Warp bridge
# ---------------------------------------------------------------------------


def _random_model(system, seed=0, base="none", activation="silu"):
    torch.manual_seed(seed)
    model = TimeModel.for_system(system, width=32, depth=3, base=base, activation=activation)
    q = system.sample_configurations(64, seed=seed)
    t = np.linspace(0.5, 3.0, 32)
    model.fit_normalization(q[:32], q[32:], t)
    return model.eval()


@pytest.mark.parametrize("backend", ["torch", "warp"])
@pytest.mark.parametrize("base", ["none", "closed_form"])
def test_gradient_reaching_warp_matches_autograd_and_finite_differences(ur5_iiwa, base, backend):
    """The time term (Warp features -> torch or Warp dense layers -> Warp chain rule, plus the closed-form
    base kernel) against the whole torch model in float64, and that against central differences."""
    model = _random_model(ur5_iiwa, base=base)
    P, S, dof = 3, 5, ur5_iiwa.dof  # 15 rows: not a multiple of the Warp layers' 4-row blocks
    q_all = ur5_iiwa.sample_configurations(P + P * S, seed=4)
    qs_np, q_np = q_all[:P].astype(np.float32), q_all[P:].astype(np.float32)
    q = wp.array(q_np, dtype=wp.float32, device="cpu")
    q_start = wp.array(qs_np, dtype=wp.float32, device="cpu")
    value = wp.zeros(P * S, dtype=wp.float32, device="cpu")
    grad = wp.zeros((P * S, dof), dtype=wp.float32, device="cpu")
    term = TimeTermMLP(model, backend=backend)
    assert term.name == "mlp" and term.unit == "s"
    term.prepare(ur5_iiwa, "cpu")
    assert term.uses_torch == (backend == "torch")
    term(q, q_start, S, True, value, grad)
    v, g = value.numpy().copy(), grad.numpy().copy()

    m64 = copy.deepcopy(model).double()
    start = torch.as_tensor(np.repeat(qs_np, S, axis=0), dtype=torch.float64)
    x = torch.as_tensor(q_np, dtype=torch.float64).requires_grad_(True)
    t64 = m64(start, x)
    (g64,) = torch.autograd.grad(t64.sum(), x)
    np.testing.assert_allclose(v, t64.detach().numpy(), rtol=1e-5, atol=1e-6)
    scale = np.abs(g64.numpy()).max()
    np.testing.assert_allclose(g, g64.numpy(), rtol=1e-4, atol=1e-5 * scale)

    h = 1e-6
    fd = np.zeros((P * S, dof))
    with torch.no_grad():
        for k in range(dof):
            e = torch.zeros(dof, dtype=torch.float64)
            e[k] = h
            fd[:, k] = ((m64(start, x + e) - m64(start, x - e)) / (2 * h)).numpy()
    np.testing.assert_allclose(fd, g64.numpy(), rtol=1e-5, atol=1e-7 * scale)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-5 * scale)
    assert np.abs(g).max() > 0

    grad.fill_(7.0)
    term(q, q_start, S, False, value, grad)
    np.testing.assert_allclose(value.numpy(), v, rtol=1e-6)
    assert np.all(grad.numpy() == 7.0)  # untouched without with_grad


_EVERY_ACTIVATION = [("silu", 4), ("softplus", 4), ("tanh", 4), ("gelu", 4), ("mish", 4), ("silu", 1)]  # 1: no skip


def _scaled_model(system, activation, depth):
    """A small model with weights scaled up so that every activation works outside its linear range."""
    torch.manual_seed(1)
    model = TimeModel.for_system(system, width=24, depth=depth, activation=activation)
    q = system.sample_configurations(40, seed=5)
    model.fit_normalization(q[:20], q[20:], np.linspace(0.5, 2.0, 20))
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(3.0)
    return model.eval(), q


@pytest.mark.parametrize(("activation", "depth"), _EVERY_ACTIVATION)
def test_hand_written_input_gradient_matches_autograd(ur5_iiwa, activation, depth):
    """network_with_input_grad (the torch backend's backward pass) against autograd, both in float64."""
    model, _ = _scaled_model(ur5_iiwa, activation, depth)
    m64 = copy.deepcopy(model).double()
    x = torch.randn(9, 6 * ur5_iiwa.dof, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    y, gx = m64.network_with_input_grad(x)
    xr = x.clone().requires_grad_(True)
    want = m64.network(xr)
    (gwant,) = torch.autograd.grad(want.sum(), xr)
    assert gwant.abs().max() > 0.1
    np.testing.assert_allclose(y.numpy(), want.detach().numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gx.numpy(), gwant.numpy(), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("backend", ["warp", "torch"])
@pytest.mark.parametrize(("activation", "depth"), _EVERY_ACTIVATION)
def test_dense_layers_match_torch_for_every_activation(ur5_iiwa, activation, depth, backend):
    """Both backends (float32) against the whole torch model (float64, autograd) for each activation."""
    model, q = _scaled_model(ur5_iiwa, activation, depth)
    rows, dof = 13, ur5_iiwa.dof
    term = TimeTermMLP(model, backend=backend)
    term.prepare(ur5_iiwa, "cpu")
    value = wp.zeros(rows, dtype=wp.float32, device="cpu")
    grad = wp.zeros((rows, dof), dtype=wp.float32, device="cpu")
    term(wp.array(q[20:20 + rows].astype(np.float32), device="cpu"), wp.array(q[:1].astype(np.float32), device="cpu"),
         rows, True, value, grad)
    m64 = copy.deepcopy(model).double()
    x = torch.as_tensor(q[20:20 + rows].astype(np.float32), dtype=torch.float64).requires_grad_(True)
    t64 = m64(torch.as_tensor(q[:1].astype(np.float32), dtype=torch.float64).expand(rows, dof), x)
    (g64,) = torch.autograd.grad(t64.sum(), x)
    scale = np.abs(t64.detach().numpy()).max()
    assert scale > 1.0  # a model far from constant
    np.testing.assert_allclose(value.numpy(), t64.detach().numpy(), rtol=1e-5, atol=1e-5 * scale)
    np.testing.assert_allclose(grad.numpy(), g64.numpy(), rtol=1e-4, atol=1e-5 * np.abs(g64.numpy()).max())


@pytest.mark.parametrize("activation", ["silu", "softplus", "tanh", "gelu", "mish"])
def test_mlp_low_precision_stays_close(ur5_iiwa, activation):
    """precision="bf16" (autocast; on the CPU too) against float32: within bf16's rounding of the output."""
    model = _random_model(ur5_iiwa, base="closed_form", activation=activation)
    q = ur5_iiwa.sample_configurations(9, seed=8).astype(np.float32)
    out = {}
    for precision in ("fp32", "bf16"):
        term = TimeTermMLP(model, backend="torch", precision=precision)
        term.prepare(ur5_iiwa, "cpu")
        assert term.precision_for(8) == precision
        value = wp.zeros(8, dtype=wp.float32, device="cpu")
        grad = wp.zeros((8, ur5_iiwa.dof), dtype=wp.float32, device="cpu")
        term(wp.array(q[1:], device="cpu"), wp.array(q[:1], device="cpu"), 8, True, value, grad)
        out[precision] = value.numpy().copy(), grad.numpy().copy()
    span = float(model.t_hi - model.t_lo)
    dv = np.abs(out["bf16"][0] - out["fp32"][0]).max()
    assert 0.0 < dv < 0.05 * span  # rounded, not garbage
    g32 = out["fp32"][1]
    assert np.abs(out["bf16"][1] - g32).max() < 0.1 * np.abs(g32).max()
    with pytest.raises(ValueError, match="precision"):
        TimeTermMLP(model, precision="fp8")


def test_predict_takes_reversed_and_strided_views(ur5_iiwa):
    """numpy views torch cannot share (negative strides) and other non-contiguous views (column slices,
    Fortran order) give the answers of their contiguous copies."""
    model = _random_model(ur5_iiwa)
    q = ur5_iiwa.sample_configurations(12, seed=4, collision_free=False)
    goals = q[::2].repeat(2, axis=0)
    want = model.predict(q[::-1].copy(), goals)
    wide = np.concatenate([q, q], axis=1)
    for view in (q[::-1], wide[::-1, : ur5_iiwa.dof], np.asfortranarray(q)[::-1], q[:, ::-1][:, ::-1][::-1]):
        np.testing.assert_array_equal(model.predict(view, goals), want)
        np.testing.assert_array_equal(model.predict(goals[::-1][::-1], view), model.predict(goals, q[::-1].copy()))
    np.testing.assert_array_equal(model.predict(q[-1, ::-1][::-1], q[0]), model.predict(q[-1].copy(), q[0]))


@pytest.fixture
def torch_default_two(monkeypatch):
    """torch on two threads, its default (as on a 2-core machine, whatever this one has); restored after."""
    import warp_etaik._src.core.threads as th

    before = torch.get_num_threads()
    monkeypatch.setattr(th, "_default", 2)
    torch.set_num_threads(2)
    yield 2
    torch.set_num_threads(before)


def _threads_seen(model):
    """A list that gets torch's thread count each time the model's first activation runs (the plain and the
    hand-written gradient pass both call it), and the hook's handle."""
    seen = []
    return seen, model.inp[1].register_forward_hook(lambda *_: seen.append(torch.get_num_threads()))


def test_mlp_term_runs_small_cpu_batches_on_one_thread_with_the_same_answer(ur5_iiwa, torch_default_two):
    """On torch's default count a small CPU call runs on one thread (restored after); a count a caller chose is
    kept; both give the same bits."""
    from warp_etaik._src.core.threads import torch_threads

    model = _random_model(ur5_iiwa)
    term = TimeTermMLP(model)
    term.prepare(ur5_iiwa, "cpu")
    rows = 48
    q = wp.array(ur5_iiwa.sample_configurations(rows, seed=1, collision_free=False).astype(np.float32))
    qs = wp.array(ur5_iiwa.sample_configurations(3, seed=2, collision_free=False).astype(np.float32))

    def run():
        value, grad = wp.zeros(rows, dtype=wp.float32), wp.zeros((rows, ur5_iiwa.dof), dtype=wp.float32)
        term(q, qs, rows // 3, True, value, grad)
        return value.numpy(), grad.numpy()

    seen, hook = _threads_seen(model)
    try:
        one = run()
        assert seen == [1] and torch.get_num_threads() == torch_default_two
        with torch_threads(3):  # chosen by the caller (scan --threads 3, say): kept
            three = run()
        assert seen == [1, 3]
    finally:
        hook.remove()
    for a, b in zip(one, three, strict=True):
        np.testing.assert_array_equal(a, b)


def test_predict_gives_the_same_answer_on_any_thread_count(ur5_iiwa, torch_default_two):
    from warp_etaik._src.core.threads import torch_threads

    model = _random_model(ur5_iiwa)
    q = ur5_iiwa.sample_configurations(4096, seed=3, collision_free=False)
    seen, hook = _threads_seen(model)
    try:
        small = model.predict(q[::2], q[1::2])  # one thread (the rule)
        with torch_threads(3):
            three = model.predict(q[::2], q[1::2])
        big = model.predict(np.repeat(q[::2], 40, axis=0), np.repeat(q[1::2], 40, axis=0), batch_size=81920)
    finally:
        hook.remove()
    assert seen == [1, 3, torch_default_two]  # above SMALL_BATCH_ROWS: torch's default
    np.testing.assert_array_equal(small, three)
    np.testing.assert_array_equal(big[::40], small)


def test_mlp_backend_and_precision_choice(ur5_iiwa):
    model = _random_model(ur5_iiwa)
    with pytest.raises(ValueError, match="backend"):
        TimeTermMLP(model, backend="auto")
    term = TimeTermMLP(model)
    term.prepare(ur5_iiwa, "cpu")
    assert term.backend == "torch" and term.uses_torch and term.precision_for(10) == "fp32"  # CPU: float32
    term._device = type("FakeCuda", (), {"is_cuda": True})()
    assert term.precision_for(10) == "tf32"  # CUDA: tensor cores
    assert TimeTermMLP(model, backend="warp").precision_for(10) == "fp32"


@pytest.mark.parametrize(("line_search", "backend"), [("auto", "torch"), ("exact", "torch"), ("exact", "warp")])
def test_solver_with_mlp_objective(ur5_iiwa, trained, line_search, backend):
    """"exact" is what "auto" runs on CUDA for small solves; the Warp dense layers make the solve a Warp graph."""
    from warp_etaik import Solver

    model, _ = trained
    q = ur5_iiwa.sample_configurations(4, seed=11)
    target = ur5_iiwa.relative_pose(q[2:])
    objective = "mlp" if backend == "torch" else TimeTermMLP(model, backend=backend)
    solver = Solver(ur5_iiwa, objective=objective, time_model=model, num_seeds=8, lbfgs_iters=10,
                    time_line_search=line_search, fused=False)  # the backends of the staged path
    res = solver.solve(target, q[:2])
    assert res.info["time_line_search"] == ("values" if line_search == "auto" else "exact")
    assert res.q.shape == (2, ur5_iiwa.dof) and np.all(np.isfinite(res.q))
    assert np.all(np.isfinite(res.terms["time"])) and np.all(np.isfinite(res.cost))
    np.testing.assert_allclose(res.terms["time"], model.predict(q[:2], res.q), rtol=1e-3)
    assert json.dumps(res.info)
    if backend == "warp":  # no torch in the solve: a Warp graph (also on the CPU device), replayed on new inputs
        graph = Solver(ur5_iiwa, objective=objective, num_seeds=8, lbfgs_iters=10, time_line_search=line_search,
                       use_graph=True, fused=False)
        graph.solve(target[::-1], q[1::-1])  # eager warm-up and capture
        again = graph.solve(target, q[:2])
        assert again.info["graph"] == "warp"
        np.testing.assert_allclose(again.q, res.q, atol=1e-5)


def test_local_pairs_are_near_the_start_and_deterministic(dual_franka):
    from warp_etaik.apps.pair_sampling import sample_pairs

    q0, q1 = sample_pairs(dual_franka, 400, seed=3, shard=1, shard_size=400, local_fraction=0.5)
    a0, a1 = sample_pairs(dual_franka, 100, seed=3, shard=1, shard_size=400, local_fraction=0.5)
    np.testing.assert_array_equal(q0[:100], a0)  # a shorter shard is a prefix of the full one
    np.testing.assert_array_equal(q1[:100], a1)
    move = np.abs(q1 - q0).max(axis=1)
    assert 0.4 < np.mean(move < 1.0) < 0.65  # about half local (uniform pairs rarely move < 1 rad)
    assert np.all(dual_franka.min_distance(q1) >= 0.0)
    assert np.all(dual_franka.within_limits(q1))


def test_residual_base_is_the_smoothed_closed_form(ur5_iiwa, tmp_path):
    """base='closed_form': torch formula == Warp smooth_time kernel, close to the exact closed form and
    TOPPRA; with a zero residual the model predicts exactly that; the base survives a checkpoint."""
    from warp_etaik._src.time.time_model import smooth_closed_form_time
    from warp_etaik.kernels.time import launch_cost_term

    sysm = ur5_iiwa
    q0 = sysm.sample_configurations(40, seed=61)
    q1 = np.clip(q0 + np.random.default_rng(62).normal(0, 0.4, q0.shape), sysm.lower, sysm.upper)
    q1[:5] = np.clip(q0[:5] + 1e-3, sysm.lower, sysm.upper)  # tiny moves
    v = torch.tensor(sysm.velocity_limits)
    a = torch.tensor(sysm.acceleration_limits)
    t_torch = smooth_closed_form_time(torch.tensor(q0), torch.tensor(q1), v, a).numpy()
    val = wp.zeros(40, dtype=wp.float64, device="cpu")
    grad = wp.zeros((40, sysm.dof), dtype=wp.float64, device="cpu")
    launch_cost_term(wp.array(q1, dtype=wp.float64, device="cpu"), wp.array(q0, dtype=wp.float64, device="cpu"),
                     wp.array(sysm.velocity_limits, dtype=wp.float64, device="cpu"),
                     wp.array(sysm.acceleration_limits, dtype=wp.float64, device="cpu"), val, grad, term="time",
                     seeds_per_problem=1, weight=1.0, accumulate=False)
    np.testing.assert_allclose(t_torch, val.numpy(), rtol=1e-9, atol=1e-12)
    exact = execution_time(sysm, q0, q1, method="closed_form")
    assert np.all(t_torch >= exact - 1e-6) and np.all(t_torch - exact < 0.03)
    model = TimeModel.for_system(sysm, width=16, depth=2, base="closed_form")
    model.fit_normalization(q0, q1, execution_time(sysm, q0, q1, method="toppra"))
    with torch.no_grad():
        model.out.weight.zero_()
        model.out.bias.fill_(-1.0)  # normalised -1 -> the smallest residual of the data
    r_min = float(model.t_lo)
    np.testing.assert_allclose(model.predict(q0, q1), t_torch + r_min, rtol=1e-5, atol=1e-6)
    path = str(tmp_path / "res.pt")
    model.save(path)
    back = TimeModel.load(path, system=sysm)
    assert back.base == "closed_form"
    np.testing.assert_allclose(back.predict(q0, q1), model.predict(q0, q1), rtol=1e-6)
    with pytest.raises(ValueError, match="base"):
        TimeModel(sysm.dof, base="toppra")
