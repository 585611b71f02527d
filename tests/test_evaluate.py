"""``warp-etaik evaluate``: the three experiments at 5 instances on the CPU device, and its argument checks."""

import json
import math
import os

import numpy as np
import pytest

from warp_etaik import load_system
from warp_etaik._src.model.robot import assets_dir
from warp_etaik._src.time.limits import Limits
from warp_etaik._src.time.timing import execution_time
from warp_etaik.apps.cli import main
from warp_etaik.apps.evaluate import _load_models
from warp_etaik.apps.experiments import EvalConfig, resolve_config

SMALL = ["--instances", "5", "--mppi-iters", "1", "--latency-queries", "1", "--device", "cpu", "--workers", "1",
         "--quiet"]
ORACLE = ["--oracle-seeds", "32", "--oracle-iters", "40", "--oracle-refine-iters", "10", "--oracle-top-k", "4"]
RUNS = {
    "general": ["--seeds", "4", "16", "--iters", "20", "--newton-seeds", "1", "4", "--newton-iters", "16", *ORACLE],
    "ablation": ["--seeds", "16", "--iters", "40", *ORACLE],
    "collision": ["--seeds", "16", "--iters", "40", "--trajopt-seeds", "4", "--trajopt-iters", "30", *ORACLE],
}
ROWS = {
    "general": ["reference", "conventional", "newton-1", "newton-4", "eta-distance-4", "eta-closed_form-4",
                "eta-mlp-4", "eta-distance-16", "eta-closed_form-16", "eta-mlp-16"],
    "ablation": ["reference", "A", "B", "C", "D", "E", "F", "D-cf", "conventional"],
    # the bundled assets/models/ur5_iiwa-trajopt.pt is collision-aware: row D (the TOPPRA model) joins
    "collision": ["reference", "C", "G", "D", "conventional"],
}
SYSTEMS = {"general": "dual_franka", "ablation": "ur5_iiwa", "collision": "ur5_iiwa"}


@pytest.fixture(scope="module", params=list(RUNS))
def run(request, tmp_path_factory):
    exp = request.param
    out = tmp_path_factory.mktemp(f"eval_{exp}")
    rc = main(["evaluate", "--experiment", exp, *SMALL, *RUNS[exp], "--out", str(out)])
    report = json.loads((out / "results.json").read_text())
    return exp, rc, out, report


@pytest.fixture(scope="module")
def systems():
    return {"dual_franka": load_system("dual_franka"),
            "ur5_iiwa": load_system("ur5_iiwa", enable=("viewpoint_sphere",))}


def test_outputs_exist_and_are_complete(run):
    exp, rc, out, report = run
    assert rc == 0
    assert report["complete"] is True
    assert [r["key"] for r in report["rows"]] == ROWS[exp]
    for f in ("results.md", "results.json", "exec_time_distribution.png", "paper_comparison.png"):
        assert (out / f).stat().st_size > (5000 if f.endswith(".png") else 500), f
    assert not list(out.glob("*.tmp*")), "temporary files left behind"
    assert set(report["plots"]) == {"exec_time_distribution.png", "paper_comparison.png"}
    md = (out / "results.md").read_text()
    for r in report["rows"]:
        assert r["label"] in md
    # the paper's numbers are in the table beside ours
    paper = {"general": "2.347", "ablation": "2.053", "collision": "3.513"}[exp]
    assert paper in md
    assert report["headline"]["paper"] == pytest.approx(
        {"general": 1.926 / 2.347, "ablation": 2.053 / 2.71, "collision": 3.40 / 3.513}[exp])
    for key in ("device", "versions", "command", "date", "settings", "system"):
        assert report[key]
    assert report["settings"]["instances"] == 5


def test_oracle_column_is_reported_and_recomputes(run):
    """Every row has the oracle gap in its summary and in results.md; the numbers follow from the per-instance
    times and the effective oracle (the cached one lowered by the rows that beat it)."""
    exp, _, out, report = run
    md = (out / "results.md").read_text()
    assert ("Execution Time / oracle" if exp == "general" else "T / oracle") in md and "Oracle: per instance" in md
    o = report["oracle"]
    assert o["cache"] == str(out / "oracle.json") and (out / "oracle.json").is_file() and o["computed"] == 5
    cached = np.array([np.nan if v is None else v for v in o["time"]])
    eff = np.array([np.nan if v is None else v for v in o["time_effective"]])
    assert np.isfinite(cached).mean() >= 0.6, "the 32-seed oracle solves most of these small instances"
    expect = np.where(np.isfinite(cached), cached, np.inf)
    for r in report["rows"]:  # the effective oracle by hand: the cached one, lowered by faster relative rows
        t, ok = np.array(r["per_instance"]["exec_time_toppra"], dtype=float), np.array(r["per_instance"]["success"])
        if not r["spec"]["absolute"]:
            expect[: len(t)] = np.minimum(expect[: len(t)], np.where(ok.astype(bool), t, np.inf))
    np.testing.assert_array_equal(eff, np.where(np.isfinite(expect), expect, np.nan))
    lowered = 0
    for r in report["rows"]:
        per, s = r["per_instance"], r["summary"]
        t, ok = np.array(per["exec_time_toppra"], dtype=float), np.array(per["success"], dtype=bool)
        n = len(t)
        if not r["spec"]["absolute"]:  # a relative row that solved an instance never beats its effective oracle
            assert np.all(t[ok] >= eff[:n][ok] * (1 - 1e-12)), r["key"]
        assert s["oracle_instances"] == int(np.isfinite(eff[:n]).sum())
        ok &= np.isfinite(eff[:n])
        ratio = t[ok] / eff[:n][ok]
        if ok.any():
            assert s["oracle_ratio_mean"] == pytest.approx(ratio.mean(), rel=1e-12)
        assert s["oracle_within_1pct"] == pytest.approx(np.sum(ratio <= 1.01) / s["oracle_instances"], abs=1e-12)
        lowered += s["oracle_lowered"]
    assert lowered == o["lowered"] == sum(b is not None for b in o["lowered_by"])


def test_instances_are_saved_and_consistent(run, systems):
    exp, _, _, report = run
    system = systems[SYSTEMS[exp]]
    inst = report["instances"]
    q0, qt, tgt = (np.array(inst[k]) for k in ("q0", "q_target", "target"))
    assert q0.shape == qt.shape == (5, system.dof) and tgt.shape == (5, 7)
    assert np.all(system.min_distance(q0) >= 0) and np.all(system.within_limits(q0))
    rel = system.relative_pose(qt)
    np.testing.assert_allclose(rel[:, :3], tgt[:, :3], atol=2e-3 if exp == "collision" else 1e-9)
    ref, tool = system.fk(qt)
    np.testing.assert_allclose(np.array(inst["target_absolute"]), np.stack([ref, tool], axis=1), atol=1e-9)
    if exp == "collision":
        # object-centric views: the sensor 0.45 m from the object centre, its +z axis looking at it
        from warp_etaik._src.model.transforms import quat_to_matrix

        v = np.array(inst["views"])
        np.testing.assert_allclose(np.linalg.norm(v[:, :3], axis=1), 0.45, atol=1e-9)
        z = quat_to_matrix(v[:, 3:])[:, :, 2]
        np.testing.assert_allclose(np.einsum("ij,ij->i", z, -v[:, :3] / 0.45), 1.0, atol=1e-9)
    ref_row = report["rows"][0]
    np.testing.assert_allclose(np.array(ref_row["per_instance"]["q"]), qt)


def test_per_instance_times_recompute_from_q(run, systems):
    exp, _, _, report = run
    system = systems[SYSTEMS[exp]]
    q0 = np.array(report["instances"]["q0"])
    for r in report["rows"]:
        per = r["per_instance"]
        q = np.array(per["q"])
        n = r["summary"]["instances"]
        assert q.shape == (n, system.dof)
        # velocity and acceleration limits only: a newton.ik answer may end slightly outside the position limits
        t = execution_time(Limits.of(system), q0[:n], q, method="toppra")
        np.testing.assert_allclose(t, per["exec_time_toppra"], rtol=1e-6, err_msg=r["key"])
        np.testing.assert_allclose(np.sum((q - q0[:n]) ** 2, axis=1), per["joint_distance"], rtol=1e-9)
        ok = np.array(per["success"], dtype=bool)
        mean = t[ok].mean() if ok.any() else None
        assert (r["summary"]["exec_time_mean"] is None) == (mean is None)
        if mean is not None:
            assert r["summary"]["exec_time_mean"] == pytest.approx(mean, rel=1e-9)
        assert r["summary"]["success_rate"] == pytest.approx(ok.mean())
        if exp == "collision":
            cf = np.array([math.inf if v is None else v for v in per["exec_time_collision_free"]])
            planned = np.array(per["plan_success"], dtype=bool)
            assert np.all(np.isfinite(cf[planned])) and not np.any(np.isfinite(cf[~planned]))
            # a collision-free trajectory is never faster than the straight line (to TOPPRA's grid error)
            assert np.all(cf[planned] >= t[planned] * (1 - 1e-3))


def _angle(qa, qb):
    """(B,) rotation angle [rad] between (B, 4) quaternions [qx, qy, qz, qw] (scipy, independent of the library)."""
    from scipy.spatial.transform import Rotation

    return (Rotation.from_quat(qa).inv() * Rotation.from_quat(qb)).magnitude()


def test_success_flags_are_real(run, systems):
    """A row's success means its q reaches that row's own target, within limits and collision-free."""
    exp, _, _, report = run
    system = systems[SYSTEMS[exp]]
    inst = report["instances"]
    tol_p, tol_r = report["settings"]["position_tolerance"], report["settings"]["rotation_tolerance"]
    for r in report["rows"]:
        per = r["per_instance"]
        q, ok = np.array(per["q"]), np.array(per["success"], dtype=bool)
        n = len(q)
        if r["spec"]["absolute"]:
            ref, tool = system.fk(q)
            ta = np.array(inst["target_absolute"])[:n]
            pe = np.maximum(np.linalg.norm(ref[:, :3] - ta[:, 0, :3], axis=1),
                            np.linalg.norm(tool[:, :3] - ta[:, 1, :3], axis=1))
            re = np.maximum(_angle(ref[:, 3:], ta[:, 0, 3:]), _angle(tool[:, 3:], ta[:, 1, 3:]))
        else:
            rel, tgt = system.relative_pose(q), np.array(inst["target"])[:n]
            pe = np.linalg.norm(rel[:, :3] - tgt[:, :3], axis=1)
            re = _angle(rel[:, 3:], tgt[:, 3:])
        np.testing.assert_allclose(pe, per["position_error"], atol=1e-7, err_msg=r["key"])
        np.testing.assert_allclose(re, per["rotation_error"], atol=1e-6, err_msg=r["key"])
        expect = ((pe <= tol_p) & (re <= tol_r) & system.within_limits(q, tol=1e-5) & (system.min_distance(q) >= 0))
        np.testing.assert_array_equal(ok, expect, err_msg=r["key"])
    # the multi-seed ETA-IK rows solve these small instances (not only the trivially easy ones)
    multi = [r for r in report["rows"] if r["spec"]["kind"] == "eta" and r["spec"]["seeds"] >= 16
             and not r["spec"]["absolute"]]
    assert multi and all(r["summary"]["success_rate"] >= 0.6 for r in multi), \
        [(r["key"], r["summary"]["success_rate"]) for r in multi]


def test_collision_row_g_says_which_model(run):
    exp, _, out, report = run
    if exp != "collision":
        pytest.skip("collision experiment only")
    g = next(r for r in report["rows"] if r["key"] == "G")
    model = report["models"]["collision"]
    assert model["collision_aware"] and model["path"].endswith("ur5_iiwa-trajopt.pt")
    assert "col. free" in g["label"] and not any("falls back" in n for n in report["notes"])
    d = next(r for r in report["rows"] if r["key"] == "D")
    assert report["models"]["time"]["path"].endswith("ur5_iiwa-toppra.pt") and "TOPPRA model" in d["label"]


def test_collision_row_g_falls_back_without_a_collision_aware_model(tmp_path):
    system = load_system("ur5_iiwa", enable=("viewpoint_sphere",))
    straight = os.path.join(assets_dir(), "models", "ur5_iiwa-toppra.pt")
    cfg = resolve_config(EvalConfig(experiment="collision", collision_model=straight, device="cpu",
                                    out=str(tmp_path)))
    notes: list = []
    models, info = _load_models(system, cfg, {"collision", "time"}, notes)
    assert not info["collision"]["collision_aware"]
    assert any("trained on straight-line labels" in n for n in notes)


def test_resume_keeps_finished_rows_and_reruns_the_rest(run, tmp_path, monkeypatch):
    """An interrupted run (rows missing, ``complete: false``) resumed with ``--resume``: the kept rows are
    not solved again and come back unchanged, the missing ones are run, and the result equals the full run."""
    import warp_etaik.apps.evaluate as ev

    exp, _, out, report = run
    if exp == "ablation":
        pytest.skip("general (baseline rows) and collision (planner columns) cover the row kinds")
    cut = len(report["rows"]) - 2
    partial = dict(report, complete=False, rows=report["rows"][:cut])
    for k in ("headline", "plots", "common_instances", "oracle"):
        partial.pop(k, None)
    # a report written before a setting existed ran at its default and resumes
    partial["settings"] = {k: v for k, v in partial["settings"].items() if k != "refine_warmup"}
    (tmp_path / "results.json").write_text(json.dumps(partial))

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    originals = {name: getattr(ev, name) for name in ("_run_eta", "_run_newton")}
    for name in originals:  # a resumed run interrupted again keeps the rows it kept
        monkeypatch.setattr(ev, name, interrupt)
    assert main(["evaluate", "--experiment", exp, *SMALL, *RUNS[exp], "--out", str(tmp_path), "--resume"]) == 130
    again = json.loads((tmp_path / "results.json").read_text())
    assert not again["complete"] and again["rows"] == json.loads(json.dumps(partial))["rows"]
    ran = []
    for name, orig in originals.items():
        monkeypatch.setattr(ev, name, lambda system, spec, *a, _orig=orig, **k: ran.append(spec.key) or _orig(
            system, spec, *a, **k))
    assert main(["evaluate", "--experiment", exp, *SMALL, *RUNS[exp], "--out", str(tmp_path), "--resume"]) == 0
    assert ran == [r["key"] for r in report["rows"][cut:]]
    new = json.loads((tmp_path / "results.json").read_text())
    assert new["complete"] is True and [r["key"] for r in new["rows"]] == ROWS[exp]
    for a, b in zip(report["rows"], new["rows"], strict=True):
        if a["key"] not in ran:
            assert a["per_instance"] == b["per_instance"] and a["latency_s"] == b["latency_s"], a["key"]
        np.testing.assert_allclose(np.array(a["per_instance"]["q"], dtype=float),
                                   np.array(b["per_instance"]["q"], dtype=float), atol=1e-6, err_msg=a["key"])
    same_success = all(a["per_instance"]["success"] == b["per_instance"]["success"]
                       for a, b in zip(report["rows"], new["rows"], strict=True))
    for a, b in zip(report["rows"], new["rows"], strict=True):
        # the common-instance means depend on every row's success flags: compare them when those agree
        keys = ("success_rate", "exec_time_mean", "exec_time_cf_mean") + (("exec_time_mean_common",) if same_success
                                                                          else ())
        for k in keys if a["key"] not in ran else ():
            x, y = a["summary"].get(k), b["summary"].get(k)
            assert (x is None) == (y is None) and (x is None or x == pytest.approx(y, rel=1e-6)), (a["key"], k, x, y)
    if same_success:
        assert new["headline"]["ours"] == pytest.approx(report["headline"]["ours"], rel=1e-6)
    # other settings: refused, naming what differs, and the file is left as it was
    before = (tmp_path / "results.json").read_text()
    argv = list(RUNS[exp])
    argv[argv.index("--iters") + 1] = "21"
    seeds = tuple(int(s) for s in argv[1:argv.index("--iters")])
    with pytest.raises(ValueError, match="other settings.*lbfgs_iters"):
        ev.evaluate(ev.EvalConfig(experiment=exp, instances=5, seeds=seeds,
                                  lbfgs_iters=21, mppi_iters=1, latency_queries=1, device="cpu", workers=1,
                                  progress=False, out=str(tmp_path), resume=True,
                                  **({"newton_seeds": (1, 4), "newton_iters": 16} if exp == "general" else
                                     {"trajopt_seeds": 4, "trajopt_iters": 30})))
    assert (tmp_path / "results.json").read_text() == before
    # a rerun without --resume would start over: refused, so that no finished row is lost
    assert main(["evaluate", "--experiment", exp, *SMALL, *RUNS[exp], "--out", str(tmp_path)]) == 2
    assert (tmp_path / "results.json").read_text() == before


def test_large_seed_thresholds_pick_instance_counts():
    from warp_etaik.apps.experiments import RowSpec, _n_for

    cfg = resolve_config(EvalConfig(instances=500, seeds=(20, 2000, 200_000), large_seeds=(1000, 20_000),
                                    large_instances=(300, 30), device="cpu"))
    assert [_n_for(RowSpec("k", "l", "eta", seeds=s), cfg) for s in (1, 20, 1000, 2000, 200_000)] == \
        [500, 500, 500, 300, 30]
    with pytest.raises(ValueError, match="same number of positive integers"):
        resolve_config(EvalConfig(large_seeds=(1000, 20_000), large_instances=(300,), device="cpu"))


def test_instances_do_not_depend_on_the_count(dual_franka):
    from warp_etaik.apps.experiments import EvalConfig, make_instances, resolve_config

    a = make_instances(dual_franka, resolve_config(EvalConfig(instances=3, device="cpu")), print)
    b = make_instances(dual_franka, resolve_config(EvalConfig(instances=70, device="cpu")), print)
    c = make_instances(dual_franka, resolve_config(EvalConfig(instances=3, device="cpu", seed=1)), print)
    np.testing.assert_array_equal(a["q0"], b["q0"][:3])
    np.testing.assert_array_equal(a["target"], b["target"][:3])
    assert not np.allclose(a["q0"], c["q0"])


@pytest.mark.parametrize("argv, message", [
    (["--experiment", "general", "--instances", "0"], "--instances must be >= 1"),
    (["--experiment", "general", "--seeds", "0", "20"], "--seeds must be positive"),
    (["--experiment", "ablation", "--seeds", "16", "32"], "takes one seed count"),
    (["--experiment", "general", "--objectives", "speed"], "--objectives must be among"),
    (["--experiment", "general", "--model", "/no/such/model.pt"], "no such file"),
    (["--experiment", "general", "--collision-model", "x.pt"], "applies to --experiment collision only"),
    (["--experiment", "general", "--device", "cuda:7"], "--device"),
    (["--experiment", "general", "--oracle-seeds", "0"], "--oracle-seeds, --oracle-top-k and --oracle-instances"),
    (["--experiment", "general", "--oracle-instances", "0"], "--oracle-seeds, --oracle-top-k and --oracle-instances"),
    (["--experiment", "general", "--refine-warmup", "-1"], "--refine-warmup and --mppi-iters must be >= 0"),
    (["--experiment", "general", "--refine-warmup", "5"], "--refine-warmup applies with --refine-seeds only"),
    (["--experiment", "general", "--refine-seeds", "8", "--refine-warmup", "35"],
     "--refine-warmup (35) must be less than the refinement's iterations (35"),
    (["--experiment", "general", "--refine-seeds", "8", "--refine-iters", "4", "--refine-warmup", "6"],
     "--refine-warmup (6) must be less than the refinement's iterations (4"),
])
def test_bad_arguments(argv, message, tmp_path, capsys):
    assert main(["evaluate", *argv, "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.json").exists()


def test_unknown_experiment_and_unwritable_out(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--experiment", "speed"])
    assert e.value.code == 2
    (tmp_path / "file").write_text("x")
    assert main(["evaluate", "--experiment", "general", "--instances", "1", "--out", str(tmp_path / "file" / "o")]) == 2
    assert "not writable" in capsys.readouterr().err


def test_model_takes_a_bundled_name_as_scan_does(tmp_path):
    from warp_etaik._src.time.time_model import bundled_model_path

    cfg = resolve_config(EvalConfig(experiment="general", model="dual_franka-toppra", device="cpu"))
    assert cfg.model == "dual_franka-toppra"
    from warp_etaik.apps.experiments import _model_path

    assert _model_path("dual_franka-toppra") == bundled_model_path("dual_franka-toppra")
    with pytest.raises(ValueError, match="--model: no such file 'dual_franka-typo', nor a bundled model"):
        resolve_config(EvalConfig(experiment="general", model="dual_franka-typo", device="cpu"))


def test_row_descriptions_and_headline_say_which_row():
    from warp_etaik.apps.experiments import RowResult, RowSpec, row_specs
    from warp_etaik.apps.results import headline

    cfg = resolve_config(EvalConfig(experiment="general", seeds=(20,), newton_seeds=(1, 20), device="cpu"))
    newton = [s for s in row_specs(cfg, False) if s.kind == "newton"]
    assert len(newton) == 2 and len({s.note for s in newton}) == 2 and len({s.label for s in newton}) == 2
    rows = {"eta-mlp-20": RowResult(spec=RowSpec("eta-mlp-20", "l", "eta", objective="mlp", seeds=20), n=0,
                                    q=np.zeros((0, 1)), exec_time=np.zeros(0), joint_distance=np.zeros(0),
                                    weighted_distance=np.zeros(0), success=np.zeros(0, bool),
                                    position_error=np.zeros(0), rotation_error=np.zeros(0),
                                    min_distance=np.zeros(0), within_limits=np.zeros(0, bool))}
    h = headline(cfg, rows)
    assert h["rows"][0] == "eta-mlp-20" and h["what"].startswith("ETA-IK-20 with the time model")
    assert "--seeds 2000" in h["what"]


def test_resume_mismatch_advice_names_the_original_command(run, tmp_path):
    import warp_etaik.apps.evaluate as ev

    exp, _, out, report = run
    if exp != "general":
        pytest.skip("one experiment covers the message")
    (tmp_path / "results.json").write_text((out / "results.json").read_text())
    with pytest.raises(ValueError) as e:
        ev.evaluate(ev.EvalConfig(experiment=exp, instances=5, seeds=(4, 16), lbfgs_iters=21, mppi_iters=1,
                                  latency_queries=1, device="cpu", workers=1, progress=False, log=False,
                                  out=str(tmp_path), resume=True, newton_seeds=(1, 4), newton_iters=16))
    msg = str(e.value)
    assert f"rerun its command `{report['command']} --resume`" in msg and "choose another --out" in msg
