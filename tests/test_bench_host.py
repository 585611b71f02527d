"""tools/bench_host.py: the host side of a solve on both paths (no timing checks)."""

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
import bench_host  # noqa: E402  (tools/ is not a package)


def test_host_side_is_the_wall_time_less_the_launch_call(ur5_iiwa, monkeypatch):
    """Each path's launch call is the one timed (it ran once a solve), and the host side is the median of the
    per-solve differences: with every launch call slowed by a known sleep, the launches' median grows by it and the
    host side does not."""
    import time

    from warp_etaik._src.ik.fused import FusedSolve
    from warp_etaik._src.ik.staged import StagedSolve

    calls = {"fused": 0, "staged": 0}
    real_run, real_staged = FusedSolve.run, StagedSolve._run

    def slow_run(self, *a, **k):
        calls["fused"] += 1
        time.sleep(0.02)
        return real_run(self, *a, **k)

    def slow_staged(self, *a, **k):
        calls["staged"] += 1
        time.sleep(0.02)
        return real_staged(self, *a, **k)

    monkeypatch.setattr(FusedSolve, "run", slow_run)
    monkeypatch.setattr(StagedSolve, "_run", slow_staged)
    for fused in (True, False):
        r = bench_host.host_side(ur5_iiwa, fused=fused, problems=2, solves=6, device="cpu")
        assert r["path"] == ("fused" if fused else "staged")
        assert calls[r["path"]] == 5 + 6
        assert r["launches_ms"] >= 20.0 and 0.0 < r["host_ms"] < 20.0
        assert np.isclose(r["wall_ms"], r["launches_ms"] + r["host_ms"], rtol=0.5)


def test_main_writes_both_paths(tmp_path):
    out = tmp_path / "host.json"
    assert bench_host.main(["--device", "cpu", "--solves", "3", "--json", str(out)]) == 0
    data = json.load(open(out))
    assert [r["path"] for r in data["rows"]] == ["fused", "staged"] and data["solves"] == 3
    assert not os.path.exists(str(out) + ".tmp")
