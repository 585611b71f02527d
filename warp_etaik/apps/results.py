"""An evaluation's results as the paper's tables: per-row summaries over the instances every row solved, the headline
ratios, the Markdown table (``results.md``) and the two plots.
"""

from __future__ import annotations

import math
import os
import statistics

import numpy as np

from .experiments import (
    PAPER,
    PAPER_HEADLINE,
    EvalConfig,
    RowResult,
    _short,
)


# ---------------------------------------------------------------------- small helpers
def _mean(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else math.nan


def _fmt(v, fmt: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt)


# ---------------------------------------------------------------------- summaries
def summarize(row: RowResult) -> dict:
    ok = row.success
    lat = row.latency
    tot = sum(b[0] for b in row.batch_times)
    probs = sum(b[1] for b in row.batch_times)
    s = dict(
        instances=row.n,
        success_rate=float(ok.mean()),
        exec_time_mean=_mean(row.exec_time[ok]),
        exec_time_median=float(np.median(row.exec_time[ok])) if ok.any() else math.nan,
        exec_time_mean_all=_mean(row.exec_time),
        joint_distance_mean=_mean(row.joint_distance[ok]),
        weighted_distance_mean=_mean(row.weighted_distance[ok]),
        position_error_mean_mm=1e3 * _mean(row.position_error[ok]),
        rotation_error_mean=_mean(row.rotation_error[ok]),
        compute_ms_median=1e3 * statistics.median(lat) if lat else math.nan,
        compute_ms_batched=1e3 * tot / probs if probs else math.nan,
        latency_queries=len(lat),
    )
    if row.cf_time is not None:
        m = ok & row.cf_success
        s.update(exec_time_cf_mean=_mean(row.cf_time[m]), plan_success_rate=float(row.cf_success[ok].mean())
                 if ok.any() else math.nan, detoured=int(sum(1 for k, meth in zip(m, row.cf_method, strict=True)
                                                              if k and meth != "straight")))
    return s


def add_common_means(report: dict, rows: dict, n_all: int) -> int:
    """Add ``exec_time_mean_common`` (and ``exec_time_cf_mean_common``) to every row's summary: the mean
    over the *common* instances, those every full-size ETA-IK row (and, for ``collision``, its planner)
    solved; the baselines (conventional IK, newton.ik) are not part of that set, their means are over
    the common instances they solved too. Rows run on fewer instances use their prefix.
    Returns the number of common instances."""
    core = [r for r in rows.values() if r.n == n_all and r.spec.kind == "eta" and r.spec.key != "conventional"]
    common = np.ones(n_all, dtype=bool)
    for r in core:
        common &= r.success
        if r.cf_success is not None:
            common &= r.cf_success
    for rj in report["rows"]:
        r = rows[rj["key"]]
        m = common[: r.n] & r.success
        rj["summary"]["exec_time_mean_common"] = _mean(r.exec_time[m])
        if r.cf_time is not None:
            rj["summary"]["exec_time_cf_mean_common"] = _mean(r.cf_time[m & r.cf_success])
        rj["summary"]["common_instances"] = int(m.sum())
    return int(common.sum())


def _paired_ratio(a: RowResult, b: RowResult, cf: bool = False) -> tuple[float, int]:
    n = min(a.n, b.n)
    m = a.success[:n] & b.success[:n]
    ta, tb = (a.cf_time, b.cf_time) if cf else (a.exec_time, b.exec_time)
    if cf:
        m &= a.cf_success[:n] & b.cf_success[:n]
    if not m.any():
        return math.nan, 0
    return float(ta[:n][m].mean() / tb[:n][m].mean()), int(m.sum())


def headline(cfg: EvalConfig, rows: dict) -> dict:
    """The issue's headline ratio, ours (paired instances) beside the paper's."""
    out = dict(PAPER_HEADLINE[cfg.experiment])
    out["paper"] = out.pop("value")
    num = den = None
    cf = False
    if cfg.experiment == "general":
        mlp = sorted((r.spec.seeds, k) for k, r in rows.items() if r.spec.kind == "eta" and r.spec.objective == "mlp")
        if mlp:
            pick = [k for s, k in mlp if s == 2000] or [k for s, k in mlp if s <= 2000][-1:] or [mlp[0][1]]
            num = pick[0]
            seeds = rows[num].spec.seeds
            if seeds != 2000:  # say which row the ratio is of: the paper's is of its 2,000-seed row
                out["what"] = (f"ETA-IK-{_short(seeds)} with the time model / single-seed conventional IK, mean "
                               f"TOPPRA time (the paper's ratio is of ETA-IK-2k; pass --seeds 2000 for that row)")
        den = "conventional"
    elif cfg.experiment == "ablation":
        num, den = "D", "reference"
    else:
        num, den, cf = "G", "C", True
    if cf and num in rows and rows[num].spec.note.startswith("fallback"):
        out["what"] += " (here (G) uses the TOPPRA fallback model)"
    if num in rows and den in rows:
        r, cnt = _paired_ratio(rows[num], rows[den], cf)
        out.update(ours=r, rows=[num, den], paired_instances=cnt,
                   meets_paper=bool(math.isfinite(r) and r <= out["paper"]))
    else:
        out.update(ours=None, rows=[num, den], paired_instances=0, meets_paper=None)
    return out


# ---------------------------------------------------------------------- report: Markdown
def _paper_for(experiment: str, key: str) -> dict:
    return PAPER[experiment].get(key, {})


def _iterations(s: dict) -> str:
    """The ETA-IK rows' iterations as the settings give them (``lbfgs_iters`` None: each solver's defaults)."""
    main = "the solver's default L-BFGS (35 with a time term, 100 for the distance surrogate)" \
        if s.get("lbfgs_iters") is None else f"{s['lbfgs_iters']} L-BFGS"
    refine = s.get("refine_iters")
    return main + (" with its default refinement" if refine is None else f", {refine} refining")


def markdown(report: dict) -> str:
    exp = report["experiment"]
    s = report["settings"]
    lines = [f"# warp-etaik evaluate: {exp}", "",
             f"- command: `{report['command']}`",
             f"- date: {report['date']}; device: {report['device']}",
             "- versions: " + ", ".join(f"{k} {v}" for k, v in report["versions"].items()),
             f"- system: `{report['system']['name']}`" + (f" with {', '.join(s['enable'])}" if s["enable"] else ""),
             f"- instances: {s['instances']} (seed {s['seed']}); ETA-IK: {_iterations(s)} + "
             f"{s['mppi_iters']} MPPI iterations; weights: distance {s['distance_weight']}, time "
             f"{s['time_weight']}; success within {1e3 * s['position_tolerance']:g} mm / "
             f"{s['rotation_tolerance']:g} rad of the row's own target, within limits, collision-free",
             ]
    for note in report["notes"]:
        lines.append(f"- note: {note}")
    lines += ["", _table(report), ""]
    h = report["headline"]
    lines += ["## Headline ratio", "",
              f"{h['what']}: ours {_fmt(h.get('ours'))} on {h.get('paired_instances', 0)} instances both rows solved "
              f"(rows {' / '.join(map(str, h['rows']))}); paper {h['paper']:.3f}. "
              + ("Meets or beats the paper's ratio." if h.get("meets_paper") else
                 "Does not reach the paper's ratio." if h.get("meets_paper") is False else "Not measured.")
              + (" Fewer than 30 paired instances: a smoke run, not a measurement."
                 if 0 < h.get("paired_instances", 0) < 30 else ""), ""]
    lines += [f"Means of times, distances and errors are over each row's successful instances; the *common* "
              f"execution times are over the {report.get('common_instances', 0)} instances every ETA-IK row "
              "solved (and planned, for the collision-free time), restricted for the baselines to those they "
              "solved too. Compute time: "
              "median wall time of single-query solves (after a warm-up solve); batched: wall time of the batched "
              "solves divided by their problems. Joint distance: sum of squared joint differences to q0 [rad^2]; "
              "weighted: sum of (dq / v_max)^2 [s^2], the distance surrogate the solver minimises.", ""]
    if "oracle" in report:
        lines += [_oracle_paragraph(report), ""]
    notes = [f"{r['label']}: {r['spec']['note']}" for r in report["rows"] if r["spec"].get("note")]
    if notes:
        lines += ["Rows: " + "; ".join(notes) + ".", ""]
    if report.get("plots"):
        lines += ["Plots: " + ", ".join(f"`{p}`" for p in report["plots"]), ""]
    return "\n".join(lines)


def _oracle_paragraph(report: dict) -> str:
    o = report["oracle"]
    st = o["settings"]
    return (f"Oracle: per instance the best TOPPRA time among the {st['top_k']} best distinct successful solutions "
            f"of an MLP-objective solve with {st['seeds']} seeds, up to {st['lbfgs_iters']} L-BFGS iterations "
            f"(early exit) and {st.get('refine_iters', 0)} refining ones without the distance tie-breaker, cached in "
            f"`{o['cache']}`; lowered to a row's time where a row that solved the relative target was faster "
            f"({o.get('lowered', 0)} instances), so no ratio is below 1. "
            f"{o.get('without_solution', 0)} instances have no oracle. T / oracle: mean ratio over the row's "
            "successful instances; within 1%: the fraction of the instances with an oracle that the row solved "
            "within 1% of it (failures count as not within).")


def _table(report: dict) -> str:
    exp = report["experiment"]
    rows = report["rows"]
    if exp == "general":  # the paper's Table exp_3: metrics as rows, methods as columns
        head = ["", ""] + [r["label"] for r in rows]
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

        def line(name, unit, key, fmt, scale=1.0, skip_ref=False):
            vals = []
            for r in rows:
                v = r["summary"].get(key)
                if (skip_ref and r["key"] == "reference") or v is None:
                    vals.append("-")
                else:
                    vals.append(str(int(v)) if fmt == "d" else _fmt(scale * v, fmt))
            out.append(f"| {name} | {unit} | " + " | ".join(vals) + " |")

        def paper(name, unit, key, fmt):
            vals = [_fmt(_paper_for(exp, r["key"]).get(key), fmt) for r in rows]
            out.append(f"| paper: {name} | {unit} | " + " | ".join(vals) + " |")

        line("Execution Time (TOPPRA)", "[s]", "exec_time_mean", ".3f")
        line("Execution Time, common instances", "[s]", "exec_time_mean_common", ".3f")
        if "oracle" in report:
            line("Execution Time / oracle (mean)", "", "oracle_ratio_mean", ".3f")
            line("Within 1% of the oracle", "[%]", "oracle_within_1pct", ".1f", 100.0)
        line("Joint Configuration Dist.", "[rad^2]", "joint_distance_mean", ".2f")
        line("Weighted joint dist.", "[s^2]", "weighted_distance_mean", ".3f")
        line("Computation Time (one query, median)", "[ms]", "compute_ms_median", ".1f", skip_ref=True)
        line("Computation Time (batched, per query)", "[ms]", "compute_ms_batched", ".2f", skip_ref=True)
        line("IK Success Rate", "[%]", "success_rate", ".1f", 100.0, skip_ref=True)
        line("Position error (mean)", "[mm]", "position_error_mean_mm", ".3f")
        line("Instances", "", "instances", "d")
        paper("Execution Time", "[s]", "exec_time", ".3f")
        paper("Joint Configuration Dist.", "[rad^2]", "joint_distance", ".2f")
        paper("Computation Time", "[ms]", "compute_ms", ".2f")
        paper("IK Success Rate", "[%]", "success", ".1f")
        p256 = PAPER["general"]["_pick_ik_256"]
        out += ["", f"Paper, no counterpart here: Pick-IK-256 threads, {p256['compute_ms']} ms, 0% success (timeout). "
                "Paper columns are filled where our row has the paper's seed count."]
        return "\n".join(out)
    cf = exp == "collision"
    orc = "oracle" in report
    head = ["method", "Exec. T. (TOPPRA) [s]"] + (["Exec. T. (collision-free) [s]", "plans ok [%]"] if cf else []) + [
        "Exec. T. common [s]"] + (["Exec. T. common (collision-free) [s]"] if cf else []) + (
        ["T / oracle", "within 1% of oracle [%]"] if orc else []) + [
        "Error [mm]", "SR [%]", "joint dist. [rad^2]", "weighted dist. [s^2]", "compute [ms/query]", "n",
        "paper Exec. T. [s]"] + (["paper Exec. T. (TrajOpt) [s]"] if cf else []) + ["paper Error [mm]", "paper SR [%]"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        s, p, ref = r["summary"], _paper_for(exp, r["key"]), r["key"] == "reference"
        vals = [r["label"], _fmt(s["exec_time_mean"])]
        if cf:
            vals += [_fmt(s.get("exec_time_cf_mean")), _fmt(None if s.get("plan_success_rate") is None else
                                                             100 * s["plan_success_rate"], ".0f")]
        vals.append(_fmt(s.get("exec_time_mean_common")))
        if cf:
            vals.append(_fmt(s.get("exec_time_cf_mean_common")))
        if orc:
            w = s.get("oracle_within_1pct")
            vals += [_fmt(s.get("oracle_ratio_mean")), _fmt(None if w is None else 100 * w, ".0f")]
        vals += [_fmt(s["position_error_mean_mm"], ".2f"), "-" if ref else _fmt(100 * s["success_rate"], ".0f"),
                 _fmt(s["joint_distance_mean"], ".2f"), _fmt(s["weighted_distance_mean"], ".3f"),
                 "-" if ref else _fmt(s["compute_ms_median"], ".1f"), str(s["instances"]), _fmt(p.get("exec_time"))]
        if cf:
            vals.append(_fmt(p.get("exec_time_cf")))
        vals += [_fmt(p.get("error_mm"), ".1f"), _fmt(p.get("success"), ".0f")]
        out.append("| " + " | ".join(vals) + " |")
    return "\n".join(out)


# ---------------------------------------------------------------------- report: plots
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _savefig(fig, path: str) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    fig.savefig(tmp, format="png", dpi=90)
    os.replace(tmp, path)


def plot_results(report: dict, rows: dict, out: str) -> list[str]:
    """``exec_time_distribution.png`` and ``paper_comparison.png``; returns the file names."""
    plt = _plt()
    exp = report["experiment"]
    cf = exp == "collision"
    labels = [r.spec.label for r in rows.values()]
    panels = [("TOPPRA", lambda r: r.exec_time[r.success])]
    if cf:
        panels.append(("collision-free trajectory", lambda r: r.cf_time[r.success & r.cf_success]))
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 0.45 * len(rows) + 2), squeeze=False)
    for ax, (name, get) in zip(axes[0], panels, strict=True):
        data = [get(r) for r in rows.values()]
        pos = [i for i, d in enumerate(data) if len(d)]
        if pos:
            try:  # matplotlib >= 3.10
                ax.boxplot([data[i] for i in pos], positions=pos, orientation="horizontal", widths=0.6,
                           showmeans=True)
            except TypeError:
                ax.boxplot([data[i] for i in pos], positions=pos, vert=False, widths=0.6, showmeans=True)
        ax.set_yticks(range(len(labels)))
        ax.set_yticklabels(labels)
        ax.invert_yaxis()
        ax.set_xlabel(f"execution time, {name} [s]")
        ax.grid(axis="x", alpha=0.3)
    fig.suptitle(f"{exp}: execution time per method (successful instances; triangles: means)")
    fig.tight_layout()
    _savefig(fig, os.path.join(out, "exec_time_distribution.png"))
    plt.close(fig)

    items = []  # (label, ours, paper): every row of ours, the paper's value beside it where it has one
    for k, r in rows.items():
        summ, p = report_row(report, k)["summary"], _paper_for(exp, k)
        items.append((r.spec.label + (" (TOPPRA)" if cf else ""), summ["exec_time_mean"], p.get("exec_time")))
        if cf:
            items.append((r.spec.label + " (collision-free)", summ.get("exec_time_cf_mean"), p.get("exec_time_cf")))
    for k, p in PAPER[exp].items():  # the paper's rows we did not run (other seed counts)
        if k not in rows and p.get("exec_time") is not None:
            items.append((f"paper only: {p.get('label', k)}", None, p["exec_time"]))
    h = report["headline"]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 0.5 * max(len(items), 3) + 2.5),
                                  gridspec_kw=dict(width_ratios=[3, 1]))
    y = np.arange(len(items))
    ours = [np.nan if v is None else v for _, v, _ in items]
    ax.barh(y - 0.2, ours, 0.4, label="ours")
    ax.barh(y + 0.2, [np.nan if p is None else p for _, _, p in items], 0.4, label="paper (RTX 4090)")
    ax.set_yticks(y)
    ax.set_yticklabels([lab for lab, _, _ in items])
    ax.invert_yaxis()
    ax.set_xlabel("mean execution time [s]")
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, frameon=False)  # above the axes: over no bar
    ax.grid(axis="x", alpha=0.3)
    ax2.bar([0, 1], [np.nan if h.get("ours") is None else h["ours"], h["paper"]], color=["C0", "C1"])
    ax2.set_xticks([0, 1])
    ax2.set_xticklabels(["ours", "paper"])
    ax2.axhline(1.0, color="0.5", lw=0.8)
    ax2.set_title(f"headline ratio {' / '.join(map(str, h['rows']))}", fontsize=9)
    fig.suptitle(f"{exp}: ours beside the paper's numbers")
    fig.tight_layout()
    _savefig(fig, os.path.join(out, "paper_comparison.png"))
    plt.close(fig)
    return ["exec_time_distribution.png", "paper_comparison.png"]


def report_row(report: dict, key: str) -> dict:
    for r in report["rows"]:
        if r["key"] == key:
            return r
    raise KeyError(key)
