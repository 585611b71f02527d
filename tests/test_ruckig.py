"""``execution_time(method="ruckig")`` against Ruckig called directly, the double-S against Ruckig, and the
``ruckig`` data-set labels."""

from __future__ import annotations

import numpy as np
import pytest
import ruckig

from warp_etaik._src.time.limits import Limits, line_limits
from warp_etaik._src.time.profiles import _double_s_segments, _taus
from warp_etaik._src.time.timing import execution_time
from warp_etaik.apps.dataset import LABELERS, build_dataset, label_pairs
from warp_etaik.apps.dataset_files import load_dataset

# Franka Panda: position, velocity, acceleration and data-sheet jerk limits
LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
VEL = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
ACC = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
JERK = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
PANDA = Limits(VEL, ACC, JERK)
PANDA_500 = Limits(VEL, ACC, np.full(7, 500.0))


def _pairs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return rng.uniform(LOWER, UPPER, (n, 7)), rng.uniform(LOWER, UPPER, (n, 7))


def _ruckig_direct(q0, q1, vel, acc, jerk, sync=ruckig.Synchronization.Phase):
    """Ruckig on all joints at once, rest to rest: (duration [s], its trajectory)."""
    dof = q0.size
    otg, inp, traj = ruckig.Ruckig(dof), ruckig.InputParameter(dof), ruckig.Trajectory(dof)
    inp.current_position, inp.target_position = list(q0), list(q1)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vel), list(acc), list(jerk)
    inp.synchronization = sync
    assert otg.calculate(inp, traj) in (ruckig.Result.Working, ruckig.Result.Finished)
    return traj.duration, traj


def _off_line(traj, q0, q1, n=9) -> float:
    """Largest distance [rad] of ``n`` samples of a Ruckig trajectory from the line ``q0 -> q1``."""
    d = q1 - q0
    worst = 0.0
    for t in np.linspace(0.0, traj.duration, n):
        p = np.asarray(traj.at_time(float(t))[0]) - q0
        worst = max(worst, float(np.max(np.abs(p - (p @ d) / (d @ d) * d))))
    return worst


@pytest.mark.parametrize("lim", [PANDA, PANDA_500], ids=["datasheet-jerk", "jerk-500"])
def test_equals_ruckig_called_directly_with_the_joint_limits(lim):
    """Where Ruckig's phase synchronisation keeps all seven joints on the straight line, its duration is ours
    to 1e-9; where it cannot (time synchronisation, a curved path), Ruckig is faster and ours is the straight
    line's time."""
    q0, q1 = _pairs(300, seed=3)
    ours = execution_time(lim, q0, q1, method="ruckig")
    on_line = 0
    for i in range(len(q0)):
        t, traj = _ruckig_direct(q0[i], q1[i], lim.velocity, lim.acceleration, lim.jerk)
        if _off_line(traj, q0[i], q1[i]) < 1e-9:
            on_line += 1
            assert ours[i] == pytest.approx(t, rel=1e-9, abs=0.0)
        else:
            assert ours[i] > t * (1.0 + 1e-9)
    assert 0.3 * len(q0) < on_line < len(q0)  # both cases are exercised


def test_equals_ruckig_called_directly_with_the_line_limits():
    """Ruckig on all joints with each joint's share of the line's limits: phase-synchronised, same duration."""
    q0, q1 = _pairs(100, seed=4)
    ours = execution_time(PANDA, q0, q1, method="ruckig")
    for i in range(len(q0)):
        d = q1[i] - q0[i]
        length, v, a, j = line_limits(d, PANDA)
        u = np.abs(d) / length
        t, traj = _ruckig_direct(q0[i], q1[i], v * u, a * u, j * u)
        assert ours[i] == pytest.approx(t, rel=1e-9, abs=0.0)
        assert _off_line(traj, q0[i], q1[i]) < 1e-9


def test_double_s_is_exact_against_ruckig():
    """The hand-written double-S: float64 segments to 1e-9, the float32 kernel to 1e-6, on random pairs
    (also short moves, where the profile does not reach the velocity or acceleration limits)."""
    q0, q1 = _pairs(400, seed=5)
    q1[:100] = q0[:100] + 1e-3 * (q1[:100] - q0[:100])  # short moves
    for lim in (PANDA, PANDA_500):
        t_ruckig = execution_time(lim, q0, q1, method="ruckig")
        t_kernel = execution_time(lim, q0, q1, method="jerk", device="cpu")
        t_segments = np.array([sum(s[0] for s in _double_s_segments(*_taus(q1[i] - q0[i], lim, True)))
                               for i in range(len(q0))])
        np.testing.assert_allclose(t_segments, t_ruckig, rtol=1e-9, atol=0.0)
        np.testing.assert_allclose(t_kernel, t_ruckig, rtol=1e-6, atol=0.0)


def test_trajectory_stays_on_the_line_within_limits():
    q0, q1 = _pairs(5, seed=6)
    times, trajs = execution_time(PANDA, q0, q1, method="ruckig", return_trajectory=True, dt=0.002)
    for i, tr in enumerate(trajs):
        assert tr.duration == pytest.approx(times[i], rel=1e-12)
        np.testing.assert_array_equal(tr.q[0], q0[i])
        np.testing.assert_array_equal(tr.q[-1], q1[i])
        d = q1[i] - q0[i]
        s = (tr.q - q0[i]) @ d / (d @ d)
        np.testing.assert_allclose(tr.q, q0[i] + s[:, None] * d, atol=1e-12)
        assert np.all(np.diff(s) >= -1e-12)
        assert np.all(np.abs(tr.qd) <= VEL * (1 + 1e-9))
        assert np.all(np.abs(tr.qdd) <= ACC * (1 + 1e-9))
        np.testing.assert_allclose(tr.qd[[0, -1]], 0.0, atol=1e-9)
        jerk = np.diff(tr.qdd, axis=0) / np.diff(tr.t)[:, None]
        assert np.all(np.abs(jerk) <= JERK * (1 + 1e-6))


def test_zero_and_tiny_moves_and_errors():
    q = np.array([0.1, 0.2, 0.3, -1.0, 0.0, 1.0, 0.0])
    assert execution_time(PANDA, q, q, method="ruckig")[0] == 0.0
    tiny = q + np.array([1e-12, 0, 0, 0, 0, 0, 0])
    assert execution_time(PANDA, q, tiny, method="ruckig")[0] == pytest.approx(
        execution_time(PANDA, q, tiny, method="jerk", device="cpu")[0], rel=1e-6)
    times, trajs = execution_time(PANDA, q, q, method="ruckig", return_trajectory=True)
    assert times[0] == 0.0 and trajs[0].t.shape == (1,)
    with pytest.raises(ValueError, match="needs jerk limits"):
        execution_time(Limits(VEL, ACC), q, tiny, method="ruckig")


def test_ruckig_labels_equal_execution_time(ur5_iiwa, tmp_path):
    assert "ruckig" in LABELERS
    q = ur5_iiwa.sample_configurations(6, seed=1)
    res = label_pairs("ruckig", ur5_iiwa, q[:3], q[3:])
    np.testing.assert_array_equal(res.t, execution_time(ur5_iiwa, q[:3], q[3:], method="ruckig"))
    out = str(tmp_path / "set")
    build_dataset(ur5_iiwa, out, pairs=8, labels="ruckig", shard_size=8, rank_starts=0, progress=False)
    q0, q1, t, meta = load_dataset(out)
    assert meta["labels"]["method"] == "ruckig"
    # the stored float32 configurations are what was labelled
    np.testing.assert_allclose(t, execution_time(ur5_iiwa, q0, q1, method="ruckig"), rtol=1e-12)
