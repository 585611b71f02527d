"""Start-goal data sets for the execution-time model: sampling, labelling, resumable shards.

A data set is a folder::

    DIR/meta.json          what it is (system fingerprint, limits, labels, seed, shard layout,
                           package versions, per-shard counts and SHA-256 checksums, label cross-check)
    DIR/shard-00000.npz    q0 (n, dof) float32 [rad], q1 (n, dof) float32 [rad], t (n,) float64 [s],
    DIR/shard-00001.npz    plus any extra per-pair columns the labeller returns
    ...
    DIR/rank.npz           held-out same-start groups for the ranking metric: starts (S, dof),
                           goals (S, G, dof) float32 [rad], t (S, G) float64 [s], plus the
                           labeller's extra columns as (S, G, ...) arrays

Both ends of every pair are uniform collision-free configurations (the paper's data
set). Shard ``i`` is a pure function of ``(seed, i, shard_size)``, so a run killed at
any moment (even ``kill -9``) resumes by regenerating exactly the shards that are
missing; every file is written to a temporary file in ``DIR`` and renamed into place.

Readers trust nothing on disk: every shard and the rank set must match the SHA-256 checksum that
``meta.json`` keeps for it, and hold finite configurations within the joint limits and finite,
non-negative times. A resumed run regenerates a file that fails these checks, and takes in a shard
that ``meta.json`` does not list yet only if its pairs are the ones its seed draws.

``pairs`` is part of what a folder is: a run that asks for another count is refused, naming both;
``grow=True`` (``--grow``) extends a set to more pairs, keeping every pair it holds.

Labels are pluggable: :data:`LABELERS` maps a name to a :class:`Labeler`, a callable
``labeler(system, q0, q1, workers=W) -> LabelResult``; add your own with
:func:`register_labeler`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..plan import register_trajopt_labeler
from ..time import LABELERS, Labeler, LabelResult, get_labeler, register_labeler
from ..time import RESERVED_COLUMNS as _RESERVED
from ..utils import module_versions
from .dataset_files import (
    _FORMAT_VERSION,
    _META,
    _RANK,
    DATASET_FORMAT,
    _check_content,
    _read_meta,
    _read_npz,
    _remove_stale_temps,
    _shard_count,
    _shard_path,
    _write_json,
    _write_npz,
)
from .label_checks import _cross_check, _straight_line_stats
from .pair_sampling import LOCAL_SCALE, _stream_seed, sample_pairs

__all__ = [
    "LABELERS",
    "LabelResult",
    "Labeler",
    "build_dataset",
    "label_pairs",
    "register_labeler",
]

_RANK_STREAM = 0xFFFFFFFF  # SeedSequence key of the rank set (shard indices never reach it)


def label_pairs(labels: str | Labeler, system, q0, q1, *, workers: int | None = None) -> LabelResult:
    """Label pairs with a registered method: ``(n, dof), (n, dof) -> LabelResult`` (times in s)."""
    return get_labeler(labels)(system, q0, q1, workers=workers)


# ---------------------------------------------------------------------------
# meta data
# ---------------------------------------------------------------------------


def _limits(system) -> dict:
    jerk = getattr(system, "jerk_limits", None)
    return {
        "lower": np.asarray(system.lower, dtype=float).tolist(),
        "upper": np.asarray(system.upper, dtype=float).tolist(),
        "velocity": np.asarray(system.velocity_limits, dtype=float).tolist(),
        "acceleration": np.asarray(system.acceleration_limits, dtype=float).tolist(),
        "jerk": None if jerk is None else np.asarray(jerk, dtype=float).tolist(),
    }


def _identity(meta: dict) -> dict:
    """What must agree between a data set folder and a run that resumes into it."""
    sysm = meta["system"]
    return {"system": f"{sysm['name']!r} ({sysm['dof']} DoF, hash {sysm['hash']})",
            "labels": meta["labels"]["method"], "label options": meta["labels"].get("options", {}),
            "seed": meta["seed"], "shard size": meta["shard_size"], "enable": sorted(meta.get("enable", [])),
            "local fraction": meta["sampler"].get("local_fraction", 0.0)}


def _new_meta(system, labeler: Labeler, *, pairs: int, seed: int, shard_size: int, enable, source,
              local_fraction: float = 0.0) -> dict:
    return {
        "format": DATASET_FORMAT,
        "version": _FORMAT_VERSION,
        "system": system.fingerprint(),
        "system_source": source,
        "enable": sorted(enable),
        "limits": _limits(system),
        "labels": {"method": labeler.name, "options": json.loads(json.dumps(labeler.options)),
                   "collision_aware": labeler.collision_aware,
                   "description": labeler.description},
        "sampler": {"kind": "uniform collision-free configurations (rejection, min_distance >= 0)",
                    "stream": "system.sample_configurations(2*shard_size, seed=SeedSequence([seed, shard]))",
                    "q0": "rows [0, n)", "q1": "rows [shard_size, shard_size + n)",
                    "local_fraction": float(local_fraction), "local_scale": list(LOCAL_SCALE)},
        "seed": int(seed),
        "pairs": int(pairs),
        "shard_size": int(shard_size),
        "num_shards": math.ceil(pairs / shard_size),
        "shards": {},
        "versions": module_versions(("numpy", "warp", "toppra", "ruckig", "torch", "scipy")),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "complete": False,
    }


def _check_resume(folder: str, old: dict, new: dict) -> None:
    """Refuse a run whose settings (:func:`_identity`) differ from the folder's, naming each difference."""
    a, b = _identity(old), _identity(new)
    diff = [k for k in a if a[k] != b[k]]
    if diff:
        lines = "; ".join(f"{k}: folder has {a[k]}, this run asks for {b[k]}" for k in diff)
        raise ValueError(f"{folder} holds a data set made with other settings ({lines}). "
                         "Use another --out folder, or repeat the original options to resume it.")


# ---------------------------------------------------------------------------
# building
# ---------------------------------------------------------------------------


def _label_in_batches(labeler: Labeler, system, q0, q1, workers: int, batch: int, bar) -> LabelResult:
    ts, extras = [], []
    for i in range(0, len(q0), batch):
        res = labeler(system, q0[i:i + batch], q1[i:i + batch], workers=workers)
        ts.append(res.t)
        extras.append(res.extra)
        if bar is not None:
            bar.update(len(res.t))
    keys = set(extras[0]) if extras else set()
    if any(set(e) != keys for e in extras):
        raise ValueError(f"labeller {labeler.name!r} returned different extra columns for different batches")
    extra = {k: np.concatenate([e[k] for e in extras]) for k in sorted(keys)}
    return LabelResult(np.concatenate(ts) if ts else np.zeros(0), extra)


def _build_shard(ctx: _Run, index: int, bar) -> dict:
    n = _shard_count(index, ctx.pairs, ctx.shard_size)
    t0 = time.perf_counter()
    q0, q1 = sample_pairs(ctx.system, n, seed=ctx.seed, shard=index, shard_size=ctx.shard_size,
                          local_fraction=ctx.local_fraction)
    t_sample = time.perf_counter() - t0
    res = _label_in_batches(ctx.labeler, ctx.system, q0, q1, ctx.workers, ctx.batch, bar)
    t_label = time.perf_counter() - t0 - t_sample
    check = _cross_check(ctx.system, q0, q1, res.t, ctx.check_per_shard)
    digest = _write_npz(_shard_path(ctx.folder, index),
                        {"q0": q0.astype(np.float32), "q1": q1.astype(np.float32), "t": res.t, **res.extra})
    info = {"count": int(n), "sha256": digest, "sample_s": round(t_sample, 3), "label_s": round(t_label, 3),
            "columns": ["q0", "q1", "t", *res.extra], "cross_check": check}
    stats = _straight_line_stats(res.t, res.extra)
    if stats is not None:
        info["straight_line"] = stats
    return info


@dataclass
class _Run:
    system: object
    labeler: Labeler
    folder: str
    pairs: int
    seed: int
    shard_size: int
    workers: int
    batch: int
    check_per_shard: int
    meta: dict
    local_fraction: float = 0.0
    progress: bool = False  # progress bars
    log: Callable | None = None  # line printer for the steps (None: quiet)


def _scan_shards(ctx: _Run) -> None:
    """Check the shard files of a resumed run against ``meta.json`` and take in those written after its last
    update (a kill between the two writes).

    A listed shard must be readable, hold the pairs ``meta.json`` says, match its checksum and pass
    :func:`_check_content`; a shard that ``meta.json`` does not list (or lists without a checksum, as data
    sets from before checksums) must in addition hold exactly the pairs that its seed draws. Any other
    file is deleted with a warning and regenerated."""
    meta, folder = ctx.meta, ctx.folder
    for index in range(int(meta["num_shards"])):
        key = f"{index:05d}"
        path = _shard_path(folder, index)
        if not os.path.exists(path):
            meta["shards"].pop(key, None)
            continue
        want = _shard_count(index, int(meta["pairs"]), int(meta["shard_size"]))
        info = meta["shards"].get(key)
        try:
            z, digest = _read_npz(path, dof=int(meta["system"]["dof"]))
            count = int(z["t"].shape[0])
            if count != want:
                raise ValueError(f"it has {count} pairs instead of {want}")
            if info is not None and info.get("sha256") is not None and info["sha256"] != digest:
                raise ValueError(f"it does not match its checksum in {_META}")
            _check_content(z, meta)
            if info is None or info.get("sha256") is None:
                _check_drawn_pairs(ctx, index, z)
        except Exception as e:  # noqa: BLE001 - any unreadable, foreign or changed file is regenerated
            print(f"warning: {path}: {e}; regenerating it", file=sys.stderr)
            os.unlink(path)
            meta["shards"].pop(key, None)
            continue
        cols = list(z)
        if info is None:
            info = meta["shards"][key] = {"count": count, "columns": cols, "cross_check": None}
        info["sha256"] = digest
        if "straight_free" in cols and not info.get("straight_line"):
            with contextlib.suppress(Exception):  # statistics only: never a reason to regenerate
                info["straight_line"] = _straight_line_stats(z["t"], {k: v for k, v in z.items()
                                                                        if k not in _RESERVED})


def _check_drawn_pairs(ctx: _Run, index: int, z: dict) -> None:
    """Raise ``ValueError`` unless shard ``index`` holds the pairs that ``(seed, index, shard_size)`` draw."""
    q0, q1 = sample_pairs(ctx.system, len(z["t"]), seed=ctx.seed, shard=index, shard_size=ctx.shard_size,
                          local_fraction=ctx.local_fraction)
    if not (np.array_equal(z["q0"], q0.astype(np.float32)) and np.array_equal(z["q1"], q1.astype(np.float32))):
        raise ValueError(f"its pairs are not those of shard {index} of this seed (a copy of another shard, or "
                         "another data set's file)")


def _summarise(meta: dict) -> None:
    checks = [s["cross_check"] for s in meta["shards"].values() if s.get("cross_check")]
    if checks:
        n = sum(c["pairs"] for c in checks)
        meta["cross_check"] = {"against": "closed_form", "pairs": n,
                               "mean_rel": sum(c["sum_rel"] for c in checks) / n,
                               "max_rel": max(c["max_rel"] for c in checks)}
    done = sum(int(s["count"]) for s in meta["shards"].values())
    meta["pairs_done"] = done
    lines = [s["straight_line"] for s in meta["shards"].values() if s.get("straight_line")]
    if lines:
        n = sum(x["pairs"] for x in lines)
        nc, na = sum(x["detour_pairs_colliding"] for x in lines), sum(x["detour_pairs_all"] for x in lines)
        meta["straight_line"] = {
            "pairs": n, "colliding": sum(x["colliding"] for x in lines), "failed": sum(x["failed"] for x in lines),
            "colliding_fraction": sum(x["colliding"] for x in lines) / max(n, 1),
            "failed_fraction": sum(x["failed"] for x in lines) / max(n, 1),
            "mean_detour_colliding": sum(x["detour_sum_colliding"] for x in lines) / nc if nc else None,
            "planned_colliding": nc,
            "mean_detour_all": sum(x["detour_sum_all"] for x in lines) / na if na else None,
            "detour": "label / closed-form straight-line time, over successfully planned pairs"}
    label_s = sum(float(s.get("label_s", 0.0)) for s in meta["shards"].values())
    sample_s = sum(float(s.get("sample_s", 0.0)) for s in meta["shards"].values())
    timed = sum(int(s["count"]) for s in meta["shards"].values() if "label_s" in s)
    if timed and label_s + sample_s > 0:
        meta["throughput"] = {"pairs_timed": timed, "label_s": round(label_s, 2), "sample_s": round(sample_s, 2),
                              "pairs_per_s": round(timed / (label_s + sample_s), 1)}


def _rank_draw(ctx: _Run, starts: int, goals: int) -> tuple[np.ndarray, np.ndarray]:
    """The rank set's starts (S, dof) and goals (S, G, dof) [rad], float32-exact, from its own stream."""
    q = ctx.system.sample_configurations(starts * (goals + 1), seed=_stream_seed(ctx.seed, _RANK_STREAM))
    q = q.astype(np.float32).astype(np.float64)
    return q[:starts], q[starts:].reshape(starts, goals, -1)


def _rank_set_problem(ctx: _Run, path: str, starts: int, goals: int) -> str | None:
    """Why the rank file at ``path`` cannot be kept for ``starts x goals`` (``None``: it can)."""
    try:
        z, digest = _read_npz(path, dof=ctx.system.dof)
    except Exception:  # noqa: BLE001 - an unreadable file is rebuilt, like a shard
        return "an unreadable file"
    shape = z["t"].shape
    if shape != (starts, goals):
        return f"the same-start ranking set of {shape[0]} x {shape[1]} (--rank-starts / --rank-goals changed)"
    known = (ctx.meta.get("rank_set") or {}).get("sha256")
    if known is not None and known != digest:
        return f"a file that does not match its checksum in {_META}"
    try:
        _check_content(z, ctx.meta)
    except ValueError as e:
        return f"a file with bad data ({e})"
    if known is None:  # written before checksums were kept: keep it only if it holds what its stream draws
        s, g = _rank_draw(ctx, starts, goals)
        if not (np.array_equal(z["starts"], s.astype(np.float32)) and np.array_equal(z["goals"], g.astype(np.float32))):
            return "a file whose starts and goals are not those of this seed"
        ctx.meta.setdefault("rank_set", {"starts": starts, "goals": goals, "file": _RANK})["sha256"] = digest
    return None


def _build_rank_set(ctx: _Run, starts: int, goals: int) -> None:
    path = os.path.join(ctx.folder, _RANK)
    if starts <= 0 or goals < 2:
        return
    if os.path.exists(path):
        problem = _rank_set_problem(ctx, path, starts, goals)
        if problem is None:
            return
        warnings.warn(f"{path}: replacing {problem} by one of {starts} starts x {goals} goals", stacklevel=2)
    n = starts * goals
    if ctx.log:
        ctx.log(f"ranking set: labelling {starts} held-out starts x {goals} goals ({n} pairs) for the same-start "
                "rank-accuracy metric")
    s, g = _rank_draw(ctx, starts, goals)
    bar = None
    if ctx.progress:
        from ..utils import progress_bar

        bar = progress_bar(n, f"{ctx.labeler.name} ranking set", True, unit="pair", smoothing=0.1)
    try:
        res = _label_in_batches(ctx.labeler, ctx.system, np.repeat(s, goals, axis=0), g.reshape(n, -1),
                                ctx.workers, ctx.batch, bar)
    finally:
        if bar is not None:
            bar.close()
    extra = {k: v.reshape(starts, goals, *v.shape[1:]) for k, v in res.extra.items()
             if k not in ("starts", "goals", "t")}
    digest = _write_npz(path, {"starts": s.astype(np.float32), "goals": g.astype(np.float32),
                               "t": res.t.reshape(starts, goals), **extra})
    ctx.meta["rank_set"] = {"starts": starts, "goals": goals, "stream": "SeedSequence([seed, 0xFFFFFFFF])",
                            "file": _RANK, "sha256": digest}


def build_dataset(system, out: str, *, pairs: int, labels: str | Labeler = "toppra", seed: int = 0,
                  shard_size: int = 10_000, workers: int | None = None, enable=(), source: str | None = None,
                  check_pairs: int = 200, rank_starts: int = 200, rank_goals: int = 8, progress: bool = True,
                  max_shards: int | None = None, local_fraction: float = 0.0, grow: bool = False,
                  log: Callable | None = None) -> dict:
    """Create (or resume) a labelled start-goal data set in folder ``out``.

    Rerunning with the same arguments resumes an interrupted set, or checks and returns a finished one.
    ``pairs`` must match the folder's count: fewer is always refused (a set is never cut down), more only
    with ``grow=True``, which keeps every pair the folder holds and adds the rest (a partly filled last
    shard is regenerated at its new size; its pairs are the first ones of the new shard).

    Args:
        system: A :class:`~warp_etaik.DualArmSystem`.
        out: Data-set folder (created if missing).
        pairs: Total number of pairs N.
        labels: A label-method name in :data:`LABELERS` or a :class:`Labeler`.
        seed: Sampler seed; shard ``i`` depends only on ``(seed, i, shard_size)``.
        shard_size: Pairs per shard file.
        workers: Label processes (``None``: every core available).
        enable: Optional obstacles/attachments switched on (recorded; must match ``system``).
        source: How to load the system again (bundled name or TOML path), recorded in ``meta.json``.
        check_pairs: Labels cross-checked against the closed form (spread over the shards).
        rank_starts: Held-out starts of the same-start ranking set (0: none).
        rank_goals: Goals per held-out start.
        progress: Show tqdm progress bars (rate and ETA) on stderr: the shards, then the rank set.
        max_shards: Stop after building this many shards (for tests and time-boxed runs).
        local_fraction: Fraction of pairs whose goal is drawn near the start (0: the paper's uniform pairs).
        grow: Allow ``pairs`` above the count of the data set in ``out`` (see above).
        log: Line printer for the steps (the rank set's labelling is announced), ``None``: quiet.

    Returns:
        The final ``meta.json`` contents.

    Raises:
        ValueError: on bad arguments, or if ``out`` holds a data set made for another system,
            label method, seed or shard size, or of another number of pairs (see ``grow``).
    """
    labeler = get_labeler(labels)
    _check_build_args(pairs, shard_size, seed, workers, check_pairs=check_pairs, rank_starts=rank_starts,
                      rank_goals=rank_goals, local_fraction=local_fraction)
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"{out} exists and is not a folder")
    os.makedirs(out, exist_ok=True)
    n_workers = _cpu_count() if workers is None else int(workers)
    with _folder_lock(out):
        return _build_locked(system, labeler, out, pairs=pairs, seed=seed, shard_size=shard_size, workers=n_workers,
                             enable=enable, source=source, check_pairs=check_pairs, rank_starts=rank_starts,
                             rank_goals=rank_goals, progress=progress, max_shards=max_shards,
                             local_fraction=float(local_fraction), grow=bool(grow), log=log)


def _build_locked(system, labeler, out, *, pairs, seed, shard_size, workers, enable, source, check_pairs,
                  rank_starts, rank_goals, progress, max_shards, local_fraction=0.0, grow=False, log=None) -> dict:
    """:func:`build_dataset` with the folder locked and the arguments checked."""
    meta, resumed = _open_meta(system, labeler, out, pairs=pairs, seed=seed, shard_size=shard_size, enable=enable,
                               source=source or _default_source(system), local_fraction=local_fraction, grow=grow)
    ctx = _Run(system, labeler, out, int(pairs), int(seed), int(shard_size), workers,
               max(256, 1024 * workers), math.ceil(check_pairs / meta["num_shards"]), meta, local_fraction,
               progress=bool(progress), log=log)
    if resumed:
        _scan_shards(ctx)
    _check_adopted(ctx)
    todo = [i for i in range(meta["num_shards"]) if f"{i:05d}" not in meta["shards"]]
    if max_shards is not None:
        todo = todo[:max_shards]
    _run_shards(ctx, todo, progress)
    if len(meta["shards"]) == meta["num_shards"]:
        _build_rank_set(ctx, rank_starts, rank_goals)
        meta["complete"] = True
    _summarise(meta)
    _write_json(os.path.join(out, _META), meta)
    return meta


def _check_adopted(ctx: _Run) -> None:
    """Cross-check shards that carry no check yet (adopted on resume after a kill before the meta update,
    or built with ``check_pairs=0``) as :func:`_build_shard` does, so ``meta.cross_check`` covers every shard."""
    if ctx.check_per_shard <= 0:
        return
    for key, info in ctx.meta["shards"].items():
        if info.get("cross_check") is None:
            z, _ = _read_npz(_shard_path(ctx.folder, int(key)), dof=ctx.system.dof)
            info["cross_check"] = _cross_check(ctx.system, z["q0"].astype(np.float64), z["q1"].astype(np.float64),
                                               z["t"], ctx.check_per_shard)


def _default_source(system) -> str:
    """How :func:`system_from_meta` loads ``system`` again: its bundled name, else its TOML file, else its name."""
    from .. import bundled_system_names

    path = getattr(system, "source", None)
    if system.name in bundled_system_names() and (path is None or os.path.basename(path) == f"{system.name}.toml"):
        return system.name
    return os.path.abspath(path) if path else system.name


@contextlib.contextmanager
def _folder_lock(folder: str):
    """Exclusive advisory lock on ``folder/.lock`` (released by the OS even on ``kill -9``)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(os.path.join(folder, ".lock"), "a") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"another run is writing to {folder}; wait for it or stop it first") from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _check_build_args(pairs, shard_size, seed, workers, *, check_pairs=0, rank_starts=0, rank_goals=1,
                      local_fraction=0.0) -> None:
    for name, v, lo in (("pairs", pairs, 1), ("shard_size", shard_size, 1), ("seed", seed, 0),
                        ("check_pairs", check_pairs, 0), ("rank_starts", rank_starts, 0),
                        ("rank_goals", rank_goals, 1)):
        if int(v) != v or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v}")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ValueError(f"workers must be an integer >= 1 or None, got {workers}")
    if not 0.0 <= float(local_fraction) <= 1.0:
        raise ValueError(f"local_fraction must be in [0, 1], got {local_fraction}")


def _open_meta(system, labeler, out, *, pairs, seed, shard_size, enable, source, local_fraction=0.0,
               grow=False) -> tuple[dict, bool]:
    """The meta data of the run: a new folder's (written at once), or the folder's own after the resume checks;
    and whether it is a resumed folder (whose shard files :func:`_scan_shards` must check)."""
    new = _new_meta(system, labeler, pairs=pairs, seed=seed, shard_size=shard_size, enable=enable, source=source,
                    local_fraction=local_fraction)
    old = _read_meta(out)
    if old is None:
        if any(n.startswith("shard-") for n in os.listdir(out)):
            raise ValueError(f"{out} holds shard files but no {_META}; refusing to mix data sets")
        _write_json(os.path.join(out, _META), new)
        return new, False
    _check_resume(out, old, new)
    _check_pairs(out, old, int(pairs), grow)
    _remove_stale_temps(out)
    if int(pairs) > int(old["pairs"]):  # --grow: a partly filled last shard is regenerated at its new size
        last = int(old["num_shards"]) - 1
        if _shard_count(last, int(old["pairs"]), int(old["shard_size"])) < int(old["shard_size"]):
            old["shards"].pop(f"{last:05d}", None)
            with contextlib.suppress(FileNotFoundError):
                os.unlink(_shard_path(out, last))
    old.update(pairs=new["pairs"], num_shards=new["num_shards"], versions=new["versions"], complete=False,
               version=_FORMAT_VERSION)
    return old, True


def _check_pairs(folder: str, old: dict, pairs: int, grow: bool) -> None:
    """Refuse a run whose ``--pairs`` differs from the folder's count, except a larger one with ``grow``."""
    have, done = int(old["pairs"]), int(old.get("pairs_done", 0))
    if pairs == have:
        return
    state = "complete" if old.get("complete") else f"{done} of them written so far"
    if pairs < have:
        raise ValueError(f"{folder} holds a data set of {have} pairs ({state}); --pairs {pairs} asks for fewer, and "
                         f"a data set is never cut down: rerun with --pairs {have}, or build the smaller set in "
                         "another --out folder")
    if not grow:
        raise ValueError(f"{folder} holds a data set of {have} pairs ({state}); this run asks for --pairs {pairs}. "
                         f"Rerun with --pairs {have} to resume or reuse it, add --grow to extend it to {pairs} pairs "
                         f"(its {have} pairs stay as they are), or use another --out folder")


def _run_shards(ctx: _Run, todo: list[int], progress: bool) -> None:
    meta = ctx.meta
    done = sum(int(s["count"]) for s in meta["shards"].values())
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=ctx.pairs, initial=done, unit="pair", desc=f"{ctx.labeler.name} labels",
                   dynamic_ncols=True, smoothing=0.1)
    try:
        for index in todo:
            meta["shards"][f"{index:05d}"] = _build_shard(ctx, index, bar)
            _summarise(meta)
            _write_json(os.path.join(ctx.folder, _META), meta)
    finally:
        if bar is not None:
            bar.close()


# the collision-free planner's labels (``--labels trajopt``), registered in the time layer's label registry
register_trajopt_labeler()
