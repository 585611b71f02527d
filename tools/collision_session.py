"""The GPU work of issue 5 (collision-aware execution time) in one script, stage by stage.

On the device machine (one H100, 16 cores, 10 minutes a call), in the second call of the kit of
``../shared/gpu/README.md`` (carry ``.gpukit2``)::

    eval "$(bash .gpukit2/install-kit.sh)" && export PYTHONPATH=$PWD:$PYTHONPATH PYTHONUNBUFFERED=1 && \
        python tools/collision_session.py --out $OUT --time-budget 420 \
        --data-to $OUT/ur5_iiwa-trajopt-data.tar 2>&1 | tee $OUT/collision_session.log

The data set (``--data``, default ``/tmp/data/ur5_iiwa-trajopt``) and the model (``--model-out``,
default ``/tmp/models/ur5_iiwa-trajopt.pt``, copied into ``--out``) stay on a warm machine, so a call
made right after this one (``--steps dataset train eval``) resumes there; on a fresh machine carry the
returned tar and pass ``--data-from`` it. At most 8 files come back from ``$OUT``: this script writes
7 (5 JSON files, the model copy, the tar), so keep ``--data`` outside ``$OUT``.

On the CPU at toy sizes (a smoke test, about 2 minutes on 2 cores)::

    python tools/collision_session.py --out /tmp/cs --data /tmp/cs/data --pairs 64 --bench-pairs 16 \
        --instances 4 --device cpu

Stages (``--steps``, default all, in this order):

bench    ``tools/bench_trajopt.py`` on ``--bench-pairs`` random collision-free pairs of ``--system`` with
         ``--enable`` (default ``ur5_iiwa``: its two tables, LiDAR, gripper and object, and the viewpoint
         sphere, as ``warp-etaik scan`` and ``warp-etaik evaluate --experiment collision`` load it): one
         warm-up, ``--bench-repeats`` timed runs, median wall time, success rate, fraction whose straight
         line collides, detours.
dataset  ``--labels trajopt`` data set of ``--pairs`` pairs in ``--data`` (the data-set machinery of
         ``warp_etaik.dataset``: resumable shards), one shard at a time; with ``--time-budget`` no shard
         is started that would end after the budget (seconds since this script started) at the rate
         seen so far, and the next call resumes. ``--data-from TAR`` unpacks an earlier call's
         ``--data-to TAR`` first (one file, so it comes back from the device machine).
train    the existing trainer (``warp-etaik train``, torch on ``--torch-device``) into ``--model-out``,
         with the held-out metrics split into pairs whose straight line is free / collides.
eval     the done criterion: ``--instances`` problems (random collision-free start, relative pose of a
         random collision-free ``q_target``), ``Solver(objective="distance")`` against
         ``Solver(objective="mlp")`` with the trained model, same seed count, and the straight-line
         TOPP-RA and collision-free execution times of the moves to both solutions
         (``execution_times_straight_and_collision_free``). Skipped without a model.

Every stage writes ``STAGE.json`` under ``--out`` when it finishes; a short Markdown table comes last.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.util
import json
import math
import os
import platform
import shutil
import sys
import tarfile
import time

T_START = time.perf_counter()
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEPS = ("bench", "dataset", "train", "eval")


def log(msg: str) -> None:
    print(f"[{time.perf_counter() - T_START:7.1f} s] {msg}", flush=True)


def write_json(out: str, name: str, data: dict) -> str:
    path = os.path.join(out, f"{name}.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, default=_jsonable)
    os.replace(tmp, path)
    log(f"wrote {path}")
    return path


def _jsonable(x):
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def read_json(out: str, name: str) -> dict | None:
    path = os.path.join(out, f"{name}.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def environment(a) -> dict:
    import numpy as np
    import warp as wp

    dev = wp.get_device(a.device)
    info = {"warp_device": str(dev), "device_name": getattr(dev, "name", str(dev)),
            "cores": len(os.sched_getaffinity(0)), "python": platform.python_version(), "numpy": np.__version__,
            "warp": wp.__version__, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "command": "python tools/collision_session.py " + " ".join(sys.argv[1:])}
    with contextlib.suppress(Exception):
        import torch

        info["torch"] = torch.__version__
        info["torch_device"] = a.torch_device
        if torch.cuda.is_available():
            info["torch_cuda_device"] = torch.cuda.get_device_name(0)
    with contextlib.suppress(Exception):
        import toppra

        info["toppra"] = toppra.__version__
    return info


# ---------------------------------------------------------------------------
# stages
# ---------------------------------------------------------------------------


def stage_bench(a, env) -> dict:
    """tools/bench_trajopt.py in this process (same Warp device and kernel cache)."""
    from warp_etaik import load_system

    spec = importlib.util.spec_from_file_location("bench_trajopt", os.path.join(ROOT, "tools", "bench_trajopt.py"))
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    # the tool loads the bundled system by name; give it the same optional obstacles as the other stages
    bench.load_system = functools.partial(load_system, enable=tuple(a.enable))
    path = os.path.join(a.out, "bench_trajopt.json")
    argv = ["--system", a.system, "--pairs", str(a.bench_pairs), "--seed", str(a.bench_seed),
            "--repeats", str(a.bench_repeats), "--device", a.device, "--out", path]
    if a.workers:
        argv += ["--workers", str(a.workers)]
    log("bench: python tools/bench_trajopt.py " + " ".join(argv))
    bench.main(argv)
    with open(path) as f:
        res = json.load(f)
    keep = ("median_wall_s", "wall_s", "warmup_s", "median_s", "success_rate", "straight_colliding_fraction",
            "planned_success_rate", "provably_infeasible_fraction",
            "success_among_colliding_not_provably_infeasible", "mean_detour", "max_detour", "failure_reasons")
    out = {"env": env, "system": a.system, "enable": a.enable, "pairs": a.bench_pairs, "repeats": a.bench_repeats,
           "seed": a.bench_seed,
           **{k: res.get(k) for k in keep}, "full": "bench_trajopt.json"}
    write_json(a.out, "bench", out)
    return out


def _unpack(tar_path: str, folder: str) -> None:
    os.makedirs(folder, exist_ok=True)
    if os.path.exists(os.path.join(folder, "meta.json")):
        log(f"dataset: {folder} already holds a data set; not unpacking {tar_path}")
        return
    with tarfile.open(tar_path) as t:
        names = t.getnames()
        if any(n.startswith(("/", "..")) or "/.." in n for n in names):
            raise ValueError(f"{tar_path}: unsafe member names")
        t.extractall(folder)
    log(f"dataset: unpacked {len(names)} files from {tar_path} into {folder}")


def _pack(folder: str, tar_path: str) -> int:
    os.makedirs(os.path.dirname(os.path.abspath(tar_path)), exist_ok=True)
    tmp = tar_path + ".tmp"
    with tarfile.open(tmp, "w") as t:
        for name in sorted(os.listdir(folder)):
            if name.startswith("."):  # lock and temporary files
                continue
            t.add(os.path.join(folder, name), arcname=name)
    os.replace(tmp, tar_path)
    size = os.path.getsize(tar_path)
    log(f"dataset: packed {folder} into {tar_path} ({size / 2**20:.1f} MiB)")
    if size > 16 * 2**20:
        log("dataset: WARNING the archive is over 16 MiB and will not come back from the device machine")
    return size


def stage_dataset(a, env) -> dict:
    from warp_etaik import load_system
    from warp_etaik.dataset import _print_summary, build_dataset

    if a.data_from and os.path.exists(a.data_from):
        _unpack(a.data_from, a.data)
    system = load_system(a.system, enable=tuple(a.enable))
    t0 = time.perf_counter()
    shards, shard_s, meta, stopped = 0, [], None, False
    while True:
        if meta is not None and meta.get("complete"):
            break
        if a.time_budget is not None:
            elapsed = time.perf_counter() - T_START
            est = max(shard_s[-3:]) if shard_s else 0.0  # the slowest of the last three shards
            if elapsed + 1.1 * est > a.time_budget:
                stopped = True
                log(f"dataset: time budget: {elapsed:.0f} s used, next shard needs about {est:.0f} s of "
                    f"{a.time_budget:.0f} s; stopping (rerun to resume)")
                break
        ts = time.perf_counter()
        meta = build_dataset(system, a.data, pairs=a.pairs, labels="trajopt", seed=a.data_seed,
                             shard_size=a.shard_size, workers=a.workers, enable=a.enable, source=a.system,
                             check_pairs=a.check_pairs,
                             rank_starts=a.rank_starts, rank_goals=a.rank_goals, progress=False, max_shards=1,
                             local_fraction=a.local_fraction)
        shard_s.append(time.perf_counter() - ts)
        shards += 1
        log(f"dataset: {meta['pairs_done']} of {meta['pairs']} pairs ({shard_s[-1]:.1f} s for the last shard"
            f"{' and the rank set' if meta.get('complete') else ''})")
    wall = time.perf_counter() - t0
    if meta is None:  # stopped before the first shard: report what the folder holds
        from warp_etaik.dataset import _read_meta

        meta = _read_meta(a.data) if os.path.isdir(a.data) else None
        if meta is None:
            out = {"env": env, "skipped": "time budget used up before the first shard"}
            write_json(a.out, "dataset", out)
            return out
    _print_summary(meta, wall)
    keep = ("pairs", "pairs_done", "complete", "num_shards", "shard_size", "seed", "throughput", "cross_check",
            "straight_line", "rank_set", "labels", "versions", "sampler")
    out = {"env": env, "folder": os.path.abspath(a.data), "shards_this_call": shards, "wall_s": wall,
           "shard_s": shard_s, "stopped_by_time_budget": stopped, **{k: meta.get(k) for k in keep}}
    if a.data_to:
        out["archive"] = {"path": a.data_to, "bytes": _pack(a.data, a.data_to)}
    write_json(a.out, "dataset", out)
    return out


def stage_train(a, env) -> dict:
    from warp_etaik.dataset import _read_meta
    from warp_etaik.time_model import TimeModel
    from warp_etaik.train import add_train_arguments, run_train

    meta = _read_meta(a.data) if os.path.isdir(a.data) else None
    if meta is None or not meta.get("complete"):
        done = 0 if meta is None else meta.get("pairs_done", 0)
        log(f"train: skipped: the data set in {a.data} is not complete ({done} pairs); run --steps dataset again")
        out = {"env": env, "skipped": f"data set incomplete ({done} pairs)"}
        write_json(a.out, "train", out)
        return out
    argv = ["--data", a.data, "--out", a.model_out, "--device", a.torch_device, "--epochs", str(a.epochs),
            "--base", a.base, "--batch-size", str(a.batch_size), "--quiet"]
    if a.threads:
        argv += ["--threads", str(a.threads)]
    if a.resume_train:
        argv.append("--resume")
    log("train: warp-etaik train " + " ".join(argv))
    os.makedirs(os.path.dirname(os.path.abspath(a.model_out)), exist_ok=True)
    t0 = time.perf_counter()
    run_train(add_train_arguments(argparse.ArgumentParser()).parse_args(argv))
    wall = time.perf_counter() - t0
    model = TimeModel.load(a.model_out)
    copy = os.path.join(a.out, os.path.basename(a.model_out))
    if os.path.abspath(copy) != os.path.abspath(a.model_out):  # so that it comes back with --out
        shutil.copy(a.model_out, copy)
        log(f"train: copied the model to {copy}")
    info = {k: v for k, v in model.training_info.items() if k not in ("history", "sweep")}
    out = {"env": env, "model": os.path.abspath(a.model_out), "wall_s": wall, "metrics": model.metrics,
           "training": info}
    write_json(a.out, "train", out)
    return out


def _solve(solver, target, q_start, max_rows: int):
    import numpy as np

    chunk = max(1, max_rows // solver.num_seeds)
    qs, ok = [], []
    t0 = time.perf_counter()
    for i in range(0, len(target), chunk):
        r = solver.solve(target[i:i + chunk], q_start[i:i + chunk])
        qs.append(r.q)
        ok.append(r.success)
    return np.concatenate(qs), np.concatenate(ok), time.perf_counter() - t0


def stage_eval(a, env) -> dict:
    import warp as wp

    from warp_etaik import Solver, load_system
    from warp_etaik.time_model import TimeModel
    from warp_etaik.trajopt import execution_times_straight_and_collision_free

    path = a.model or a.model_out
    if not os.path.isfile(path) and not a.model:  # the copy that train left in --out
        path = os.path.join(a.out, os.path.basename(a.model_out))
    if not os.path.isfile(path):
        log(f"eval: skipped: no collision-aware model at {path}")
        out = {"env": env, "skipped": f"no model at {path}"}
        write_json(a.out, "eval", out)
        return out
    system = load_system(a.system, enable=tuple(a.enable))
    dev = wp.get_device(a.device)
    model = TimeModel.load(path, system=system, device=f"cuda:{dev.ordinal}" if dev.is_cuda else "cpu")
    M = a.instances
    q_start = system.sample_configurations(M, seed=a.eval_seed)
    q_target = system.sample_configurations(M, seed=a.eval_seed + 1)
    target = system.relative_pose(q_target)
    plan_kw = dict(device=dev, workers=a.workers)
    res, per = {}, {}
    for objective in ("distance", "mlp"):
        solver = Solver(system, objective=objective, time_model=model if objective == "mlp" else None,
                        num_seeds=a.ik_seeds, device=dev)
        _solve(solver, target[:1], q_start[:1], a.max_rows)  # warm-up (kernels, torch)
        q, ok, solve_s = _solve(solver, target, q_start, a.max_rows)
        log(f"eval: {objective}: {int(ok.sum())} of {M} IK successes in {solve_s:.1f} s; timing the moves")
        t0 = time.perf_counter()
        et = execution_times_straight_and_collision_free(system, q_start, q, **plan_kw)
        per[objective] = (ok, et)
        reasons: dict[str, int] = {}
        for why in (w for w, good, f in zip(et.reasons, ok, et.failed, strict=True) if good and f):
            reasons[why.split(" (")[0]] = reasons.get(why.split(" (")[0], 0) + 1
        res[objective] = {"ik_success": int(ok.sum()), "solve_s": solve_s, "time_s": time.perf_counter() - t0,
                          "all_ik_successes": et.summary(ok), "plan_failures": reasons}
    common = per["distance"][0] & per["mlp"][0] & ~per["distance"][1].failed & ~per["mlp"][1].failed
    for objective, (_, et) in per.items():
        res[objective]["common"] = et.summary(common)
    d, m = res["distance"]["common"], res["mlp"]["common"]
    better = None
    if d["mean_collision_free_s"] is not None:
        better = m["mean_collision_free_s"] < d["mean_collision_free_s"]
    out = {"env": env, "system": a.system, "enable": a.enable, "model": os.path.abspath(path), "instances": M,
           "ik_seeds": a.ik_seeds, "seed": a.eval_seed,
           "common_rows": int(common.sum()), "objectives": res, "mlp_shorter_collision_free": better,
           "common": "rows where both objectives' IK succeeded and both moves were planned collision-free"}
    write_json(a.out, "eval", out)
    return out


# ---------------------------------------------------------------------------
# summary
# ---------------------------------------------------------------------------


def _f(v, fmt=".3f", scale=1.0) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v * scale, fmt)


def summary_table(r: dict) -> str:
    rows = []
    b = r.get("bench")
    if b:
        rows += [(f"bench: {b['pairs']} pairs, median wall [s] ({b['repeats']} runs after warm-up)",
                  _f(b["median_wall_s"], ".2f")),
                 ("bench: success / straight line collides",
                  f"{_f(b['success_rate'], '.1f', 100)}% / {_f(b['straight_colliding_fraction'], '.1f', 100)}%"),
                 ("bench: success among colliding, not provably infeasible",
                  f"{_f(b['success_among_colliding_not_provably_infeasible'], '.1f', 100)}%")]
    d = r.get("dataset")
    if d and "skipped" in d:
        rows.append(("dataset", d["skipped"]))
    elif d:
        sl = d.get("straight_line") or {}
        thr = d.get("throughput") or {}
        rows += [("dataset: pairs done / asked (complete)", f"{d['pairs_done']} / {d['pairs']} ({d['complete']})"),
                 ("dataset: straight line collides / planner failed",
                  f"{_f(sl.get('colliding_fraction'), '.1f', 100)}% / {_f(sl.get('failed_fraction'), '.1f', 100)}%"),
                 ("dataset: mean detour, colliding pairs / all", f"{_f(sl.get('mean_detour_colliding'), '.4f')} / "
                  f"{_f(sl.get('mean_detour_all'), '.4f')}"),
                 ("dataset: pairs/s (this call's wall [s])", f"{_f(thr.get('pairs_per_s'), '.1f')} "
                  f"({_f(d['wall_s'], '.0f')})")]
    t = r.get("train")
    if t and "metrics" in t:
        parts = [("all", t["metrics"])] + list(t["metrics"].get("split", {}).items())
        for name, m in parts:
            rows.append((f"train: {name} ({m['val_pairs']} held out): MAE [s] / Spearman / rank acc, model vs "
                         "closed form",
                         f"{_f(m['model']['mae_s'], '.4f')} / {_f(m['model']['spearman'], '.4f')} / "
                         f"{_f(m['model']['rank_acc'], '.4f')} vs {_f(m['closed_form']['mae_s'], '.4f')} / "
                         f"{_f(m['closed_form']['spearman'], '.4f')} / {_f(m['closed_form']['rank_acc'], '.4f')}"))
    elif t:
        rows.append(("train", t.get("skipped", "-")))
    e = r.get("eval")
    if e and "objectives" in e:
        for obj in ("distance", "mlp"):
            o = e["objectives"][obj]
            c = o["common"]
            nf = o["all_ik_successes"]["failed"]
            rows.append((f"eval: {obj}, {e['ik_seeds']} seeds: IK success, plan failures; straight TOPPRA / "
                         f"collision-free mean [s] on {e['common_rows']} common rows",
                         f"{o['ik_success']}/{e['instances']}, {nf}; {_f(c['mean_straight_s'])} / "
                         f"{_f(c['mean_collision_free_s'])}"))
        rows.append(("eval: mlp shorter collision-free time than distance", str(e["mlp_shorter_collision_free"])))
    elif e:
        rows.append(("eval", e.get("skipped", "-")))
    lines = ["| what | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.environ.get("OUT", "collision_out"), help="JSON results (default $OUT)")
    p.add_argument("--steps", nargs="+", choices=STEPS, default=list(STEPS))
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--enable", nargs="*", default=["viewpoint_sphere"],
                   help="optional obstacles of the system (default viewpoint_sphere, as `warp-etaik scan` and "
                   "`warp-etaik evaluate --experiment collision` load ur5_iiwa; a collision-aware model only loads "
                   "for the same collision model); `--enable` alone: the tables and attachments only")
    p.add_argument("--device", default="cuda:0", help="Warp device (default cuda:0)")
    p.add_argument("--torch-device", default=None, help="torch device for training (default: cuda, or cpu "
                   "when --device is cpu)")
    p.add_argument("--workers", type=int, default=None, help="TOPP-RA processes (default: every core)")
    p.add_argument("--time-budget", type=float, default=None,
                   help="seconds since the start after which no new data-set shard is started")
    # bench
    p.add_argument("--bench-pairs", type=int, default=1024)
    p.add_argument("--bench-repeats", type=int, default=3)
    p.add_argument("--bench-seed", type=int, default=0)
    # dataset
    p.add_argument("--data", default="/tmp/data/ur5_iiwa-trajopt", help="data-set folder (resumed if it exists)")
    p.add_argument("--data-from", default=None, help="tar of an earlier call's data set, unpacked into --data "
                   "when --data holds none")
    p.add_argument("--data-to", default=None, help="write the data set as one tar here after the dataset stage")
    p.add_argument("--pairs", type=int, default=100_000)
    p.add_argument("--shard-size", type=int, default=5000, help="pairs per shard (keep it when resuming)")
    p.add_argument("--data-seed", type=int, default=0)
    p.add_argument("--local-fraction", type=float, default=0.5, help="as `warp-etaik dataset` (default 0.5)")
    p.add_argument("--rank-starts", type=int, default=None,
                   help="held-out ranking starts (default min(200, max(2, pairs // 500)))")
    p.add_argument("--rank-goals", type=int, default=8)
    p.add_argument("--check-pairs", type=int, default=200)
    # train
    p.add_argument("--model-out", default=None, help="checkpoint (default /tmp/models/SYSTEM-trajopt.pt, which "
                   "stays on a warm device machine; a copy goes to --out)")
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--base", choices=("none", "closed_form"), default="closed_form",
                   help="model the time (none) or the detour over the smoothed closed form (default)")
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--resume-train", action="store_true", help="continue an interrupted training (MODEL.state)")
    # eval
    p.add_argument("--model", default=None, help="model for eval (default --model-out, else its copy in --out)")
    p.add_argument("--instances", type=int, default=1000)
    p.add_argument("--ik-seeds", type=int, default=64, help="IK seeds per problem, both objectives (default 64)")
    p.add_argument("--eval-seed", type=int, default=7001)
    p.add_argument("--max-rows", type=int, default=200_000, help="largest problems x seeds per solve call")
    a = p.parse_args(argv)
    if a.torch_device is None:
        a.torch_device = "cpu" if a.device == "cpu" else "cuda"
    if a.rank_starts is None:
        a.rank_starts = min(200, max(2, a.pairs // 500))
    if a.model_out is None:
        a.model_out = os.path.join("/tmp/models", f"{a.system}-trajopt.pt")
    return a


def main(argv=None) -> int:
    a = parse_args(argv)
    if a.device != "cpu":  # the device machine starts bare: keep the kernel cache inside the call
        os.environ.setdefault("WARP_CACHE_PATH", "/tmp/warpcache")
    import warp as wp

    wp.config.quiet = True
    wp.init()
    wp.set_device(a.device)  # the planner's data-set labels run on Warp's default device
    os.makedirs(a.out, exist_ok=True)
    env = environment(a)
    log(f"collision session: steps {' '.join(a.steps)}; {env['device_name']} ({env['warp_device']}), "
        f"{env['cores']} cores, torch {env.get('torch', '-')} on {a.torch_device}")
    results = {}
    stages = {"bench": stage_bench, "dataset": stage_dataset, "train": stage_train, "eval": stage_eval}
    for step in STEPS:
        if step in a.steps:
            log(f"=== {step}")
            results[step] = stages[step](a, env)
        else:
            results[step] = read_json(a.out, step)
    print(f"\ncollision session done in {time.perf_counter() - T_START:.0f} s\n", flush=True)
    print(summary_table(results), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
