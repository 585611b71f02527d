"""Plots of a scan: joint position and velocity profiles, per-view move times per method."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["plot_scan", "times_by_view"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def times_by_view(moves: list[dict], n_views: int) -> tuple[np.ndarray, np.ndarray]:
    """Per view (in the order of the views list), the TOPPRA time [s] of the move that arrives there and
    that move's place in the executed order (1-based); NaN / 0 for a view the chain does not visit.

    Args:
        moves: A method's executed moves (``MethodResult.views``), each with ``view`` and ``time``.
        n_views: Number of views.

    Returns:
        ``(times (n_views,), place (n_views,) int)``.
    """
    times, place = np.full(n_views, np.nan), np.zeros(n_views, dtype=int)
    for k, m in enumerate(moves):
        times[int(m["view"])], place[int(m["view"])] = float(m["time"]), k + 1
    return times, place


def plot_scan(system, results: dict, trajs: dict, out: str, *, dwell: float = 0.0) -> list[str]:
    """Write ``profiles_<method>.png`` and ``view_times.png`` into ``out``; returns the file names.

    Args:
        system: The scanned system (its name, joint names and the reference robot's DoF).
        results: Method name -> ``MethodResult`` (``views``: the executed moves, with ``view``, ``time``
            [s] and ``arrive`` [s]; ``toppra_total`` [s]).
        trajs: Method name -> the executed ``TimedTrajectory`` (moves and dwells).
        out: Output folder.
        dwell: The pause at every view [s] that the trajectories hold (``ScanConfig.dwell``), said in the
            profiles' titles.
    """
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    files = []
    na = system.reference.dof
    names = list(system.joint_names)
    for name, traj in trajs.items():
        moves = results[name].views
        fig, ax = plt.subplots(2, 2, figsize=(13, 7.5), sharex=True)
        for col, (sl, arm) in enumerate(((slice(0, na), "reference"), (slice(na, None), "tool"))):
            lines = ax[0, col].plot(traj.t, traj.q[:, sl])
            ax[1, col].plot(traj.t, traj.qd[:, sl])
            ax[0, col].set_title(f"{arm} robot joint positions [rad]")
            ax[1, col].set_title(f"{arm} robot joint velocities [rad/s]")
            ax[1, col].set_xlabel("time [s]")
            for r in (0, 1):
                for m in moves:
                    ax[r, col].axvline(m["arrive"], color="0.6", lw=0.8, zorder=0)
                    if dwell > 0:
                        ax[r, col].axvspan(m["arrive"], m["arrive"] + dwell, color="0.9", zorder=-1, lw=0)
            handles, labels = list(lines), [n.split("/", 1)[-1] for n in names[sl]]  # the title names the robot
            handles.append(Line2D([], [], color="0.6", lw=0.8))
            labels.append("arrival at a view")
            if dwell > 0:
                handles.append(Patch(color="0.9"))
                labels.append(f"dwell at the view ({dwell:g} s)")
            ax[0, col].legend(handles, labels, fontsize=7, ncol=2, framealpha=0.8)
        moving = float(sum(m["time"] for m in moves))
        end = float(traj.t[-1]) if len(traj.t) else moving
        fig.suptitle(f"{system.name}: scan with {name}: {len(moves)} moves {moving:.2f} s"
                     + (f" + {len(moves)} dwells of {dwell:g} s" if dwell > 0 else "") + f" = {end:.2f} s")
        fig.tight_layout()
        f = f"profiles_{name}.png"
        fig.savefig(os.path.join(out, f), dpi=90)
        plt.close(fig)
        files.append(f)
    n_views = 1 + max((int(m["view"]) for r in results.values() for m in r.views), default=-1)
    fig, ax = plt.subplots(figsize=(max(8.0, 0.9 * n_views + 3.0), 4.5))
    width = 0.8 / max(1, len(results))
    x = np.arange(n_views)
    for i, (name, r) in enumerate(results.items()):
        t, place = times_by_view(r.views, n_views)
        pos = x + (i - (len(results) - 1) / 2) * width
        bars = ax.bar(pos, t, width, label=f"{name} ({np.nansum(t):.2f} s)")
        for b, k in zip(bars, place, strict=True):
            if k:
                ax.annotate(f"#{k}", (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", va="bottom",
                            fontsize=7, xytext=(0, 1), textcoords="offset points")
    ax.set_xticks(x)
    ax.set_xticklabels([str(v) for v in x])
    ax.set_xlabel("view (index in the list of views); #k above a bar: the k-th move of that method's executed order")
    ax.set_ylabel("TOPPRA time [s]")
    ax.set_title("time of the move to each view")
    ax.margins(y=0.15)
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "view_times.png"), dpi=90)
    plt.close(fig)
    files.append("view_times.png")
    return files
