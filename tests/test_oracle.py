"""The oracle of ``warp-etaik evaluate``: its cache (written once, reused, extended, refused when stale or damaged)
and the arithmetic of the oracle gap, on 3 tiny instances on the CPU device."""

import json
import math

import numpy as np
import pytest

import warp_etaik.apps.oracle as oracle_mod
from warp_etaik.apps.cli import main
from warp_etaik.apps.experiments import EvalConfig, RowResult, RowSpec, make_instances, resolve_config
from warp_etaik.apps.oracle import OracleCacheError, oracle_times
from warp_etaik.apps.oracle_gap import effective_oracle, gap_summary
from warp_etaik.time import toppra_times

TINY = dict(experiment="general", mppi_iters=1, oracle_seeds=32, oracle_iters=30, oracle_refine_iters=10,
            oracle_top_k=4, device="cpu", workers=1, progress=False, log=False)


def _cfg(tmp_path, **kw):
    return resolve_config(EvalConfig(**dict(TINY, instances=3, out=str(tmp_path), **kw)))


@pytest.fixture(scope="module")
def computed(dual_franka, tmp_path_factory):
    """A cache of 3 instances, computed once."""
    out = tmp_path_factory.mktemp("oracle")
    cfg = _cfg(out)
    inst = make_instances(dual_franka, cfg, print)
    return cfg, inst, oracle_times(dual_franka, inst, cfg, log=lambda *a: None), out


def _no_solve(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("the oracle solved an instance the cache holds")

    monkeypatch.setattr(oracle_mod, "_solve_chunk", refuse)


def test_oracle_is_a_real_solution_and_its_toppra_time(computed, dual_franka):
    cfg, inst, o, out = computed
    assert o["computed"] == 3 and o["cache"] == str(out / "oracle.json")
    t, q = o["time"], o["q"]
    assert np.all(np.isfinite(t)) and q.shape == (3, dual_franka.dof)
    np.testing.assert_allclose(toppra_times(inst["q0"], q, dual_franka, workers=1), t, rtol=1e-9)
    rel = dual_franka.relative_pose(q)
    assert np.all(np.linalg.norm(rel[:, :3] - inst["target"][:, :3], axis=1) <= cfg.position_tolerance)
    assert np.all(dual_franka.within_limits(q, tol=1e-5)) and np.all(dual_franka.min_distance(q) >= 0)
    # the best of 32 seeds' distinct solutions is no slower than the reference configuration, on average
    assert t.mean() <= toppra_times(inst["q0"], inst["q_target"], dual_franka, workers=1).mean()


def test_cache_is_reused_not_recomputed(computed, dual_franka, monkeypatch):
    cfg, inst, o, out = computed
    before = (out / "oracle.json").read_bytes()
    _no_solve(monkeypatch)
    again = oracle_times(dual_franka, inst, cfg, log=lambda *a: None)
    assert again["computed"] == 0
    np.testing.assert_array_equal(again["time"], o["time"])
    np.testing.assert_array_equal(again["q"], o["q"])
    again = oracle_times(dual_franka, inst, _cfg(out, oracle="cached"), log=lambda *a: None)
    assert again["computed"] == 0 and (out / "oracle.json").read_bytes() == before
    # a run on fewer instances uses the prefix and leaves the file alone
    two = resolve_config(EvalConfig(**dict(TINY, instances=2, out=str(out))))
    inst2 = make_instances(dual_franka, two, print)
    np.testing.assert_array_equal(oracle_times(dual_franka, inst2, two, log=lambda *a: None)["time"], o["time"][:2])
    # --oracle-instances 2: the third instance has no oracle
    part = oracle_times(dual_franka, inst, _cfg(out, oracle_instances=2), log=lambda *a: None)
    assert part["instances"] == 2 and part["computed"] == 0 and np.isnan(part["time"][2])
    np.testing.assert_array_equal(part["time"][:2], o["time"][:2])
    assert (out / "oracle.json").read_bytes() == before
    # the rows' MPPI iterations are not the oracle's: a run with other --mppi-iters reuses the cache
    other = _cfg(out, mppi_iters=0, oracle="cached")
    np.testing.assert_array_equal(oracle_times(dual_franka, inst, other, log=lambda *a: None)["time"], o["time"])
    assert json.loads((out / "oracle.json").read_text())["settings"]["mppi_iters"] == oracle_mod.MPPI_ITERS


@pytest.mark.parametrize("change, cause", [
    (dict(oracle_seeds=33), r"other settings \(seeds\)"),
    (dict(oracle_iters=31), r"other settings \(lbfgs_iters\)"),
    (dict(oracle_refine_iters=11), r"other settings \(refine_iters\)"),
    (dict(oracle_top_k=5), r"other settings \(top_k\)"),
    (dict(position_tolerance=2e-3), r"other settings \(position_tolerance\)"),
    (dict(seed=1), r"other settings \(solver_seed\)"),
])
def test_cache_of_other_settings_or_instances_is_refused(computed, dual_franka, tmp_path, change, cause):
    cfg, inst, o, out = computed
    path = tmp_path / "oracle.json"
    path.write_bytes((out / "oracle.json").read_bytes())
    other = _cfg(tmp_path, **change)
    with pytest.raises(OracleCacheError, match=cause):
        oracle_times(dual_franka, make_instances(dual_franka, other, print), other, log=lambda *a: None)
    assert path.read_bytes() == (out / "oracle.json").read_bytes()


def test_cache_of_other_instances_is_refused(computed, dual_franka, tmp_path):
    cfg, inst, o, out = computed
    (tmp_path / "oracle.json").write_bytes((out / "oracle.json").read_bytes())
    mine = _cfg(tmp_path)
    for key in ("q0", "target"):  # the same settings, instance 1 another start or another target
        other = {k: np.array(v, copy=True) for k, v in inst.items()}
        other[key][1, 0] += 1e-6
        with pytest.raises(OracleCacheError, match="holds other instances \\(instance 1 differs"):
            oracle_times(dual_franka, other, mine, log=lambda *a: None)
    np.testing.assert_array_equal(oracle_times(dual_franka, inst, mine, log=lambda *a: None)["time"], o["time"])


def test_damaged_cache_is_refused(computed, dual_franka, tmp_path):
    cfg, inst, o, out = computed
    path = tmp_path / "oracle.json"
    data = json.loads((out / "oracle.json").read_text())
    data["instances"]["1"]["time"] *= 0.5  # an edited time: the checksum no longer matches
    path.write_text(json.dumps(data))
    mine = _cfg(tmp_path)
    with pytest.raises(OracleCacheError, match="damaged"):
        oracle_times(dual_franka, inst, mine, log=lambda *a: None)
    path.write_text((out / "oracle.json").read_text()[:-200])  # truncated
    with pytest.raises(OracleCacheError, match="cannot be read"):
        oracle_times(dual_franka, inst, mine, log=lambda *a: None)
    path.write_text(json.dumps(dict(format="something else")))
    with pytest.raises(OracleCacheError, match="not a version-1 oracle cache"):
        oracle_times(dual_franka, inst, mine, log=lambda *a: None)


def test_missing_cache_is_an_error_when_required(dual_franka, tmp_path, capsys):
    cfg = _cfg(tmp_path, oracle="cached")
    with pytest.raises(OracleCacheError, match="--oracle cached: no oracle cache at"):
        oracle_times(dual_franka, make_instances(dual_franka, cfg, print), cfg, log=lambda *a: None)
    assert main(["evaluate", "--experiment", "general", "--instances", "2", "--device", "cpu", "--quiet",
                 "--oracle", "cached", "--out", str(tmp_path / "o")]) == 2
    assert "--oracle cached: no oracle cache at" in capsys.readouterr().err


def test_interrupted_oracle_keeps_finished_instances_and_extends(computed, dual_franka, tmp_path, monkeypatch):
    """One instance a solve (max_rows = seeds): interrupted after the first, the cache holds it; the next run solves
    only the two others and gets the same answers as the uninterrupted run."""
    cfg0, inst, o, out = computed
    cfg = _cfg(tmp_path, max_rows=32)
    real, calls = oracle_mod._solve_chunk, []

    def interrupt_second(*a, **k):
        calls.append(list(a[3]))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(oracle_mod, "_solve_chunk", interrupt_second)
    with pytest.raises(KeyboardInterrupt):
        oracle_times(dual_franka, inst, cfg, log=lambda *a: None)
    assert list(json.loads((tmp_path / "oracle.json").read_text())["instances"]) == ["0"]
    monkeypatch.setattr(oracle_mod, "_solve_chunk", lambda *a, **k: calls.append(list(a[3])) or real(*a, **k))
    again = oracle_times(dual_franka, inst, cfg, log=lambda *a: None)
    assert again["computed"] == 2 and calls[2:] == [[1], [2]]
    np.testing.assert_allclose(again["time"], o["time"], rtol=1e-6)
    # a larger run reuses the three and solves only the new ones
    five = resolve_config(EvalConfig(**dict(TINY, instances=5, out=str(tmp_path), max_rows=32)))
    more = oracle_times(dual_franka, make_instances(dual_franka, five, print), five, log=lambda *a: None)
    assert more["computed"] == 2 and calls[4:] == [[3], [4]]
    np.testing.assert_array_equal(more["time"][:3], again["time"])


def _row(key, t, ok, absolute=False):
    t = np.asarray(t, dtype=float)
    z = np.zeros(len(t))
    return RowResult(spec=RowSpec(key, key, "eta", absolute=absolute), n=len(t), q=np.zeros((len(t), 1)),
                     success=np.asarray(ok, dtype=bool), position_error=z, rotation_error=z, min_distance=z,
                     within_limits=np.ones(len(t), bool), exec_time=t, joint_distance=z, weighted_distance=z)


def test_gap_arithmetic_by_hand():
    oracle = np.array([2.0, 1.0, math.nan, 4.0])
    rows = {"a": _row("a", [2.01, 1.5, 3.0, 3.0], [True, True, True, False]),  # fails instance 3: no lowering
            "b": _row("b", [1.8, 1.2], [True, True]),  # lowers instance 0 (a prefix row: two instances)
            "abs": _row("abs", [0.1, 0.1, 0.1, 0.1], [True] * 4, absolute=True)}  # another problem: ignored
    eff, by = effective_oracle(oracle, rows)
    np.testing.assert_array_equal(eff, [1.8, 1.0, 3.0, 4.0])
    assert by == ["b", None, "a", None]
    # row a: ratios 2.01/1.8, 1.5/1.0, 3.0/3.0 over its solved instances; within 1%: only instance 2 of 4
    s = gap_summary(rows["a"].exec_time, rows["a"].success, eff)
    assert s["oracle_ratio_mean"] == pytest.approx((2.01 / 1.8 + 1.5 + 1.0) / 3)
    assert s["oracle_within_1pct"] == pytest.approx(1 / 4) and s["oracle_instances"] == 4
    s = gap_summary(rows["b"].exec_time, rows["b"].success, eff)
    assert s["oracle_ratio_mean"] == pytest.approx((1.0 + 1.2) / 2) and s["oracle_within_1pct"] == 0.5
    assert s["oracle_instances"] == 2
    # the 1% margin: 1.0099 is within, 1.0101 is not; an instance without an oracle counts nowhere
    s = gap_summary(np.array([1.0099, 1.0101, 5.0]), np.ones(3, bool), np.array([1.0, 1.0, math.nan]))
    assert s["oracle_within_1pct"] == 0.5 and s["oracle_instances"] == 2
    assert s["oracle_ratio_mean"] == pytest.approx((1.0099 + 1.0101) / 2)
    # --oracle-instances 2: the instances past the oracle's get none, not a row's time
    eff, by = effective_oracle(oracle, rows, covered=2)
    np.testing.assert_array_equal(eff[:2], [1.8, 1.0])
    assert np.all(np.isnan(eff[2:])) and by == ["b", None, None, None]
    assert gap_summary(rows["a"].exec_time, rows["a"].success, eff)["oracle_instances"] == 2
    s = gap_summary(np.array([1.0]), np.zeros(1, bool), np.array([1.0]))
    assert math.isnan(s["oracle_ratio_mean"]) and s["oracle_within_1pct"] == 0.0


def test_evaluate_prints_the_column_and_reuses_its_cache(tmp_path, capsys):
    argv = ["evaluate", "--experiment", "general", "--instances", "2", "--seeds", "4", "--iters", "10",
            "--objectives", "distance", "--newton-seeds", "--mppi-iters", "1", "--latency-queries", "1", "--device",
            "cpu", "--workers", "1", "--no-progress", "--oracle-seeds", "16", "--oracle-iters", "20",
            "--oracle-refine-iters", "5", "--oracle-top-k", "2", "--out", str(tmp_path)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "oracle: 2 of 2 instances to solve" in printed
    table = {line.split("|")[1].strip(): line for line in printed.splitlines() if line.startswith("| ")}
    assert "Execution Time / oracle (mean)" in table and "Within 1% of the oracle" in table
    report = json.loads((tmp_path / "results.json").read_text())
    ratio = [r["summary"]["oracle_ratio_mean"] for r in report["rows"]]
    assert all(v is None or v >= 1.0 for v in ratio) and any(v is not None for v in ratio)
    cells = [c.strip() for c in table["Execution Time / oracle (mean)"].split("|")[3:-1]]
    assert cells == [f"{v:.3f}" if v is not None else "-" for v in ratio]
    within = [c.strip() for c in table["Within 1% of the oracle"].split("|")[3:-1]]
    assert within == [f"{100 * r['summary']['oracle_within_1pct']:.1f}" for r in report["rows"]]
    # the rerun into the same folder finds every instance in the cache
    assert main(argv + ["--resume", "--oracle", "cached"]) == 0
    assert "oracle: 2 instances from" in capsys.readouterr().out
