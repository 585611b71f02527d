"""Plots of a scan: joint position and velocity profiles, per-view move times per method."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["plot_scan"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_scan(system, results: dict, trajs: dict, out: str) -> list[str]:
    """Write ``profiles_<method>.png`` and ``view_times.png`` into ``out``; returns the file names."""
    plt = _plt()
    files = []
    na = system.reference.dof
    for name, traj in trajs.items():
        fig, ax = plt.subplots(2, 2, figsize=(13, 7), sharex=True)
        for col, (sl, arm) in enumerate(((slice(0, na), "reference"), (slice(na, None), "tool"))):
            ax[0, col].plot(traj.t, traj.q[:, sl])
            ax[1, col].plot(traj.t, traj.qd[:, sl])
            ax[0, col].set_title(f"{arm} robot joint positions [rad]")
            ax[1, col].set_title(f"{arm} robot joint velocities [rad/s]")
            ax[1, col].set_xlabel("time [s]")
            for m in results[name].views:
                for r in (0, 1):
                    ax[r, col].axvline(m["arrive"], color="0.8", lw=0.8, zorder=0)
        fig.suptitle(f"{system.name}: scan with {name} (total {results[name].toppra_total:.2f} s)")
        fig.tight_layout()
        f = f"profiles_{name}.png"
        fig.savefig(os.path.join(out, f), dpi=90)
        plt.close(fig)
        files.append(f)
    fig, ax = plt.subplots(figsize=(10, 4))
    names = list(results)
    width = 0.8 / max(1, len(names))
    for i, name in enumerate(names):
        t = [m["time"] for m in results[name].views]
        ax.bar(np.arange(len(t)) + i * width, t, width, label=f"{name} ({sum(t):.2f} s)")
    ax.set_xlabel("move (in executed order)")
    ax.set_ylabel("TOPPRA time [s]")
    ax.set_title("time per move")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "view_times.png"), dpi=90)
    plt.close(fig)
    files.append("view_times.png")
    return files
