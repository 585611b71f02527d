"""Trajectories a controller takes: ``TimedTrajectory.to_joint_trajectory``, the JSON / CSV writers and
``warp-etaik scan --export``."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from warp_etaik._src.time.export import (
    export_moves,
    joint_trajectories,
    write_joint_trajectory_csv,
    write_joint_trajectory_json,
)
from warp_etaik._src.time.limits import Limits
from warp_etaik._src.time.timing import execution_time
from warp_etaik._src.time.trajectory import TimedTrajectory
from warp_etaik.apps.cli import main


@pytest.fixture(scope="module")
def move(dual_franka):
    """A TOPP-RA-timed straight move of both Pandas (sampled every 10 ms) and its system."""
    q = dual_franka.sample_configurations(2, seed=3)
    _, (traj,) = execution_time(dual_franka, q[0], q[1], method="toppra", return_trajectory=True, dt=0.01)
    return dual_franka, traj


def _arrays(jt):
    pts = jt["points"]
    return (np.array([p["time_from_start"] for p in pts]), np.array([p["positions"] for p in pts]),
            np.array([p["velocities"] for p in pts]), np.array([p["accelerations"] for p in pts]))


def test_shape_and_rate(move):
    system, traj = move
    jts = traj.to_joint_trajectory(system)
    assert list(jts) == ["reference", "tool"]
    for arm, robot in (("reference", system.reference), ("tool", system.tool)):
        jt = jts[arm]
        assert jt["joint_names"] == list(robot.joint_names)
        assert all(set(p) == {"positions", "velocities", "accelerations", "time_from_start"} for p in jt["points"])
        t, q, qd, qdd = _arrays(jt)
        assert q.shape == qd.shape == qdd.shape == (t.size, robot.dof)
        assert t[0] == 0.0 and t[-1] == traj.duration  # the last point exactly at the end
        np.testing.assert_allclose(np.diff(t)[:-1], 1.0 / 250.0, rtol=1e-9)
        assert 0.0 < t[-1] - t[-2] <= 1.0 / 250.0 + 1e-12
        assert t.size == int(np.ceil(traj.duration * 250.0 - 1e-9)) + 1
    t, *_ = _arrays(traj.to_joint_trajectory(system, rate_hz=1000.0)["tool"])
    np.testing.assert_allclose(np.diff(t)[:-1], 1e-3, rtol=1e-9)


def test_equal_to_the_timed_trajectory_at_its_own_samples(move):
    """At the rate of the trajectory's own samples (100 Hz), the export is the trajectory."""
    system, traj = move
    jts = traj.to_joint_trajectory(system, rate_hz=100.0)
    t, q, qd, qdd = (np.concatenate(x, axis=-1) if x[0].ndim == 2 else x[0]
                     for x in zip(*(_arrays(jts[a]) for a in ("reference", "tool")), strict=True))
    np.testing.assert_allclose(t, traj.t - traj.t[0], atol=1e-12)
    np.testing.assert_array_equal(q, traj.q)
    np.testing.assert_array_equal(qd, traj.qd)
    np.testing.assert_array_equal(qdd, traj.qdd)


def test_finite_differences_of_positions_match_velocities(move):
    system, traj = move
    acc = system.acceleration_limits
    for arm, sl in (("reference", slice(0, 7)), ("tool", slice(7, 14))):
        t, q, qd, qdd = _arrays(traj.to_joint_trajectory(system, rate_hz=250.0)[arm])
        h = np.diff(t)
        central = (q[2:-1] - q[:-3]) / (t[2:-1] - t[:-3])[:, None]  # uniform interior samples
        err = np.abs(central - qd[1:-2])
        # exact on constant-acceleration pieces; where the acceleration switches, within h * a / 2
        assert np.median(err) < 1e-9
        assert np.all(err <= 0.5 * h[0] * acc[sl] + 1e-9)
        trapezoid = np.abs(np.diff(q, axis=0) - 0.5 * h[:, None] * (qd[1:] + qd[:-1]))
        assert np.all(trapezoid <= h[:, None] ** 2 * acc[sl])
        np.testing.assert_allclose(qd[[0, -1]], 0.0, atol=1e-9)


def test_every_sample_is_checked_against_the_limits(move):
    system, traj = move
    fast = TimedTrajectory(t=traj.t * 0.8, q=traj.q, qd=traj.qd / 0.8, qdd=traj.qdd / 0.64)
    with pytest.raises(ValueError, match=r"joint '(reference|tool)/\w+' is beyond its (velocity|acceleration) "
                                         r"limit at t = [\d.e+-]+ s"):
        fast.to_joint_trajectory(system)
    # a single sample beyond the position limit, between two samples of an otherwise valid trajectory
    q = traj.q.copy()
    k = len(q) // 2
    q[k, 3] = system.upper[3] + 0.01
    with pytest.raises(ValueError, match=r"joint 'reference/\w+4' is beyond its position limit at t = "):
        TimedTrajectory(t=traj.t, q=q, qd=traj.qd, qdd=traj.qdd).to_joint_trajectory(system, rate_hz=100.0)
    with pytest.raises(ValueError, match="rate_hz"):
        traj.to_joint_trajectory(system, rate_hz=0.0)
    with pytest.raises(ValueError, match="tolerance"):
        traj.to_joint_trajectory(system, tolerance=-1.0)


def test_limits_object_is_one_arm_and_a_static_trajectory_one_point():
    lim = Limits(np.full(3, 2.0), np.full(3, 10.0), np.full(3, 500.0))
    _, (tr,) = execution_time(lim, np.zeros(3), np.array([0.5, -0.2, 0.1]), method="ruckig", return_trajectory=True,
                              dt=0.001)
    jts = joint_trajectories(tr, lim, rate_hz=500.0)
    assert list(jts) == ["arm"] and jts["arm"]["joint_names"] == ["joint_0", "joint_1", "joint_2"]
    assert jts["arm"]["points"][-1]["positions"] == [0.5, -0.2, 0.1]
    _, (still,) = execution_time(lim, np.zeros(3), np.zeros(3), method="ruckig", return_trajectory=True)
    assert len(joint_trajectories(still, lim)["arm"]["points"]) == 1


def test_json_and_csv_writers(move, tmp_path):
    system, traj = move
    jt = traj.to_joint_trajectory(system)["tool"]
    write_joint_trajectory_json(str(tmp_path / "a.json"), jt)
    write_joint_trajectory_csv(str(tmp_path / "a.csv"), jt)
    assert json.loads((tmp_path / "a.json").read_text()) == jt
    with open(tmp_path / "a.csv", newline="") as f:
        rows = list(csv.reader(f))
    names = jt["joint_names"]
    assert rows[0] == ["time_from_start", *(f"{n}_position" for n in names), *(f"{n}_velocity" for n in names),
                       *(f"{n}_acceleration" for n in names)]
    data = np.array(rows[1:], dtype=np.float64)
    t, q, qd, qdd = _arrays(jt)
    np.testing.assert_array_equal(data, np.column_stack([t, q, qd, qdd]))
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_export_moves_writes_nothing_when_a_move_is_refused(move, tmp_path):
    system, traj = move
    fast = TimedTrajectory(t=traj.t * 0.5, q=traj.q, qd=traj.qd / 0.5, qdd=traj.qdd / 0.25)
    with pytest.raises(ValueError, match="move 1: joint"):
        export_moves(str(tmp_path / "x"), system, [traj, fast])
    assert not (tmp_path / "x").exists() or not os.listdir(tmp_path / "x")


def test_cli_scan_export_writes_the_files(tmp_path):
    out, exp = tmp_path / "scan", tmp_path / "export"
    assert main(["scan", "--views", "2", "--method", "distance", "--compare", "--num-seeds", "8", "--top-k", "1",
                 "--no-simulate", "--no-reorder", "--out", str(out), "--export", str(exp), "--export-rate", "200",
                 "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    index = json.loads((exp / "index.json").read_text())
    moves = report["methods"]["distance"]["views"]
    assert index["rate_hz"] == 200.0 and len(index["moves"]) == len(moves) == 2
    assert report["export"]["folder"] == str(exp)
    for k, (entry, m) in enumerate(zip(index["moves"], moves, strict=True)):
        assert entry["move"] == k and entry["view"] == m["view"]
        assert entry["duration"] == pytest.approx(m["time"], rel=1e-12)
        for arm in ("reference", "tool"):
            assert entry["files"][arm] == {"json": f"move_{k}_{arm}.json", "csv": f"move_{k}_{arm}.csv"}
            jt = json.loads((exp / f"move_{k}_{arm}.json").read_text())
            assert jt["joint_names"] == index["arms"][arm]
            assert len(jt["points"]) == entry["points"] == int(np.ceil(m["time"] * 200.0 - 1e-9)) + 1
            assert (exp / f"move_{k}_{arm}.csv").exists()
        end = np.concatenate([json.loads((exp / f"move_{k}_{a}.json").read_text())["points"][-1]["positions"]
                              for a in ("reference", "tool")])
        np.testing.assert_allclose(end, m["q"], atol=1e-12)
    assert main(["scan", "--views", "2", "--out", str(tmp_path / "s2"), "--export", str(exp), "--export-rate", "0",
                 "--quiet"]) == 2
