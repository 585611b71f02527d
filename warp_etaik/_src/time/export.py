"""Trajectories a controller takes: per arm, in the shape of ``trajectory_msgs/JointTrajectory``.

:func:`joint_trajectories` (also :meth:`TimedTrajectory.to_joint_trajectory
<warp_etaik.time.TimedTrajectory.to_joint_trajectory>`) resamples a timed joint trajectory of a
system at a control rate and splits it per arm into dicts::

    {"joint_names": [...],                      # the arm's URDF joint names
     "points": [{"positions": [...],            # [rad] (prismatic joints: [m])
                 "velocities": [...],           # [rad/s]
                 "accelerations": [...],        # [rad/s^2]
                 "time_from_start": 0.004},     # [s], a float (ROS splits it into sec and nanosec)
                ...]}

Every sample is checked against the system's position, velocity and acceleration limits. The writers
put one arm's trajectory in a JSON file of that shape (:func:`write_joint_trajectory_json`) or a CSV file
(:func:`write_joint_trajectory_csv`: a ``time_from_start`` column, then ``<joint>_position``,
``<joint>_velocity`` and ``<joint>_acceleration`` columns), atomically. :func:`export_moves` writes the
moves of a scan (``warp-etaik scan --export DIR``): ``move_<k>_<arm>.json`` and ``.csv`` per move and arm,
and an ``index.json`` that lists them.
"""

from __future__ import annotations

import io
import os

import numpy as np

from ..core.checks import check_real
from ..core.files import atomic_write, write_json
from ..core.sampling import POSITION_LIMIT_TOLERANCE, sample_times

__all__ = [
    "DEFAULT_RATE_HZ",
    "LIMIT_TOLERANCE",
    "arm_groups",
    "check_limits",
    "export_moves",
    "joint_trajectories",
    "resample",
    "write_joint_trajectory_csv",
    "write_joint_trajectory_json",
]

DEFAULT_RATE_HZ = 250.0
"""Default control rate of an exported trajectory [Hz]."""

LIMIT_TOLERANCE = 0.01
"""Default relative tolerance of the velocity and acceleration checks of an export (1 %: the collision-free
planner accepts samples up to 0.5 % over a limit, and resampling between samples adds a little)."""


def _check_rate(rate_hz: float) -> float:
    check_real("rate_hz", rate_hz, positive=True, what="a positive finite control rate [Hz]")
    return float(rate_hz)


def arm_groups(system) -> list[tuple[str, slice, list[str]]]:
    """The arms of a system: ``(arm name, slice of its joints in q, its joint names)`` each.

    A :class:`~warp_etaik.DualArmSystem` has ``"reference"`` and ``"tool"`` (the URDF joint names); any other
    system-like object (such as :class:`~warp_etaik.time.Limits`) is one arm, ``"arm"``, with the object's
    ``joint_names`` if it has them, else ``joint_0``, ``joint_1``, ...
    """
    arms = [(name, getattr(system, name, None)) for name in ("reference", "tool")]
    if all(arm is not None and hasattr(arm, "joint_names") for _, arm in arms):
        out, start = [], 0
        for name, arm in arms:
            out.append((name, slice(start, start + int(arm.dof)), list(arm.joint_names)))
            start += int(arm.dof)
        return out
    dof = int(np.asarray(system.velocity_limits).size)
    names = list(getattr(system, "joint_names", None) or [f"joint_{k}" for k in range(dof)])
    return [("arm", slice(0, dof), names)]


def resample(traj, rate_hz: float = DEFAULT_RATE_HZ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A timed trajectory at a fixed rate, its last sample exactly at the end.

    Positions and velocities are the cubic Hermite interpolant of the trajectory's samples (positions and
    their time derivative; exact where the motion between two samples is a cubic, as in TOPP-RA's
    constant-acceleration and Ruckig's constant-jerk pieces), accelerations are interpolated linearly (so
    they stay between the neighbouring samples). At times that are sample times of ``traj`` the values are
    its own.

    Args:
        traj: a :class:`~warp_etaik.time.TimedTrajectory` (``t`` (N,) [s], ``q``, ``qd``, ``qdd`` (N, dof)).
        rate_hz: sampling rate [Hz], positive.

    Returns:
        ``(t, q, qd, qdd)``: (M,) times from the start [s] (``0, 1/rate, ...``, then the end) and (M, dof)
        positions [rad], velocities [rad/s], accelerations [rad/s^2].

    Raises:
        ValueError: for a bad ``rate_hz``.
    """
    rate = _check_rate(rate_hz)
    t0 = np.asarray(traj.t, dtype=np.float64) - float(traj.t[0])
    q, qd, qdd = (np.asarray(x, dtype=np.float64) for x in (traj.q, traj.qd, traj.qdd))
    ts = sample_times(float(t0[-1]), 1.0 / rate)
    if t0.size == 1:
        rep = lambda x: np.repeat(x[:1], ts.size, axis=0)  # noqa: E731
        return ts, rep(q), rep(qd), rep(qdd)
    i = np.clip(np.searchsorted(t0, ts, side="right") - 1, 0, t0.size - 2)
    h = t0[i + 1] - t0[i]
    safe = np.where(h > 0.0, h, 1.0)
    tau = np.where(h > 0.0, (ts - t0[i]) / safe, 0.0)[:, None]
    hh = h[:, None]
    tau2, tau3 = tau * tau, tau * tau * tau
    pos = ((2 * tau3 - 3 * tau2 + 1) * q[i] + (tau3 - 2 * tau2 + tau) * hh * qd[i]
           + (3 * tau2 - 2 * tau3) * q[i + 1] + (tau3 - tau2) * hh * qd[i + 1])
    vel = ((6 * tau2 - 6 * tau) * (q[i] - q[i + 1]) / safe[:, None] + (3 * tau2 - 4 * tau + 1) * qd[i]
           + (3 * tau2 - 2 * tau) * qd[i + 1])
    acc = (1 - tau) * qdd[i] + tau * qdd[i + 1]
    return ts, pos, vel, acc


def check_limits(system, t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, *,
                 tolerance: float = LIMIT_TOLERANCE) -> None:
    """Raise ``ValueError`` at the first sample beyond a limit of ``system``, naming the joint and the time.

    Args:
        system: a :class:`~warp_etaik.DualArmSystem` or any object with ``velocity_limits`` and
            ``acceleration_limits`` ((dof,) arrays); position limits ``lower`` and ``upper`` are checked
            where it has them (within :data:`~warp_etaik._src.sampling.POSITION_LIMIT_TOLERANCE`).
        t: (M,) sample times [s]; q, qd, qdd: (M, dof) positions [rad], velocities [rad/s] and
            accelerations [rad/s^2].
        tolerance: relative tolerance of the velocity and acceleration limits.
    """
    check_real("tolerance", tolerance, what="a finite fraction >= 0")
    tol = float(tolerance)
    names = [f"{arm}/{n}" for arm, _, arm_names in arm_groups(system) for n in arm_names]
    checks = []
    lower, upper = getattr(system, "lower", None), getattr(system, "upper", None)
    if lower is not None and upper is not None:
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        checks.append(("position", q, lo - POSITION_LIMIT_TOLERANCE, hi + POSITION_LIMIT_TOLERANCE, "rad"))
    for what, x, lim, unit in (("velocity", qd, system.velocity_limits, "rad/s"),
                               ("acceleration", qdd, system.acceleration_limits, "rad/s^2")):
        bound = np.asarray(lim, dtype=np.float64) * (1.0 + tol)
        checks.append((what, x, -bound, bound, unit))
    for what, x, lo, hi, unit in checks:
        bad = ~((x >= lo) & (x <= hi))  # NaN fails too
        if np.any(bad):
            s, k = (int(v[0]) for v in np.nonzero(bad))
            raise ValueError(f"joint {names[k]!r} is beyond its {what} limit at t = {t[s]:.6g} s: {x[s, k]:.6g} "
                             f"{unit}, limits [{lo[k]:.6g}, {hi[k]:.6g}] {unit} ({int(bad.any(axis=1).sum())} "
                             "sample(s) beyond)")


def joint_trajectories(traj, system, *, rate_hz: float = DEFAULT_RATE_HZ,
                       tolerance: float = LIMIT_TOLERANCE) -> dict[str, dict]:
    """A timed trajectory of ``system`` as one ``trajectory_msgs/JointTrajectory``-shaped dict per arm.

    Args:
        traj: a :class:`~warp_etaik.time.TimedTrajectory` of all the system's joints.
        system: the system it moves (see :func:`arm_groups`, :func:`check_limits`).
        rate_hz: control rate [Hz] of the points (:func:`resample`); the last point is at the end.
        tolerance: relative tolerance of the velocity and acceleration checks.

    Returns:
        ``{arm: {"joint_names": [...], "points": [{"positions", "velocities", "accelerations",
        "time_from_start"}, ...]}}`` (lists of floats; ``time_from_start`` [s]).

    Raises:
        ValueError: for a bad ``rate_hz`` or ``tolerance``, a trajectory whose DoF is not the system's, or a
            sample beyond a position, velocity or acceleration limit (naming the joint and the time).
    """
    groups = arm_groups(system)
    dof = sum(sl.stop - sl.start for _, sl, _ in groups)
    if traj.q.shape[1] != dof:
        raise ValueError(f"traj has {traj.q.shape[1]} joints but the system has {dof}")
    t, q, qd, qdd = resample(traj, rate_hz)
    check_limits(system, t, q, qd, qdd, tolerance=tolerance)
    out = {}
    for arm, sl, names in groups:
        pos, vel, acc = q[:, sl].tolist(), qd[:, sl].tolist(), qdd[:, sl].tolist()
        out[arm] = {"joint_names": names,
                    "points": [{"positions": pos[s], "velocities": vel[s], "accelerations": acc[s],
                                "time_from_start": float(t[s])} for s in range(t.size)]}
    return out


def write_joint_trajectory_json(path: str, jt: dict) -> None:
    """Write one arm's JointTrajectory-shaped dict (see :func:`joint_trajectories`) as JSON, atomically."""
    write_json(path, jt)


def write_joint_trajectory_csv(path: str, jt: dict) -> None:
    """Write one arm's JointTrajectory-shaped dict as CSV, atomically: a header row ``time_from_start``,
    ``<joint>_position`` ..., ``<joint>_velocity`` ..., ``<joint>_acceleration`` ... ([s], [rad], [rad/s],
    [rad/s^2]), then one row per point, numbers to full float64 precision."""
    names = jt["joint_names"]
    buf = io.StringIO()
    buf.write(",".join(["time_from_start", *(f"{n}_{what}" for what in ("position", "velocity", "acceleration")
                                             for n in names)]) + "\n")
    for p in jt["points"]:
        row = [p["time_from_start"], *p["positions"], *p["velocities"], *p["accelerations"]]
        buf.write(",".join(repr(float(v)) for v in row) + "\n")
    text = buf.getvalue()
    atomic_write(path, lambda f: f.write(text), mode="w")


def export_moves(folder: str, system, trajs, *, rate_hz: float = DEFAULT_RATE_HZ,
                 tolerance: float = LIMIT_TOLERANCE, moves: list[dict] | None = None) -> dict:
    """Write the moves of a chain for a controller: ``move_<k>_<arm>.json`` and ``move_<k>_<arm>.csv`` per move
    ``k`` (0, 1, ...) and arm, and ``index.json``.

    Every move is resampled and checked before the first file is written, so a move beyond a limit leaves
    the folder as it was. Each move starts and ends at rest; pauses between moves are not in the files.

    Args:
        folder: output folder (created if missing).
        system: the system the trajectories move.
        trajs: one :class:`~warp_etaik.time.TimedTrajectory` per move.
        rate_hz: control rate [Hz].
        tolerance: relative tolerance of the velocity and acceleration checks.
        moves: optional JSON-able facts per move (such as the view it goes to), merged into its index entry.

    Returns:
        The index (also in ``index.json``): ``format``, ``rate_hz``, ``units``, ``arms`` (arm -> joint names)
        and ``moves`` (per move: ``move``, ``duration`` [s], ``points`` and ``files`` (arm -> {"json", "csv"})).

    Raises:
        ValueError: as :func:`joint_trajectories`, naming the move; or if ``moves`` has the wrong length.
    """
    rate = _check_rate(rate_hz)
    if moves is not None and len(moves) != len(trajs):
        raise ValueError(f"moves has {len(moves)} entries for {len(trajs)} trajectories")
    per_move = []
    for k, tr in enumerate(trajs):
        try:
            per_move.append(joint_trajectories(tr, system, rate_hz=rate, tolerance=tolerance))
        except ValueError as e:
            raise ValueError(f"move {k}: {e}") from None
    index = {"format": "trajectory_msgs/JointTrajectory per arm (time_from_start in seconds)", "rate_hz": rate,
             "units": {"time_from_start": "s", "positions": "rad", "velocities": "rad/s",
                       "accelerations": "rad/s^2"},
             "arms": {arm: names for arm, _, names in arm_groups(system)}, "moves": []}
    os.makedirs(folder, exist_ok=True)
    for k, jts in enumerate(per_move):
        files = {}
        for arm, jt in jts.items():
            stem = f"move_{k}_{arm}"
            write_joint_trajectory_json(os.path.join(folder, stem + ".json"), jt)
            write_joint_trajectory_csv(os.path.join(folder, stem + ".csv"), jt)
            files[arm] = {"json": stem + ".json", "csv": stem + ".csv"}
        points = next(iter(jts.values()))["points"]
        entry = {"move": k, **(moves[k] if moves is not None else {}), "duration": points[-1]["time_from_start"],
                 "points": len(points), "files": files}
        index["moves"].append(entry)
    write_json(os.path.join(folder, "index.json"), index)
    return index
