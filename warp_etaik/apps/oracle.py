"""The oracle of an evaluation: per instance, the best TOPP-RA time found by a very large converged solve, cached.

For each instance the oracle solves the instance's relative target from its start ``q0`` with ``--oracle-seeds``
seeds (default 200,000), the MLP objective with the system's TOPP-RA time model (``--model``, else the bundled one),
:data:`MPPI_ITERS` MPPI iterations (whatever the rows' ``--mppi-iters``), up to ``--oracle-iters`` L-BFGS
iterations with the staged solve's early exit on every device (a window in which no instance's best seed lowers its
cost by more than :data:`EARLY_EXIT` relative stops the solve; the fused solve's per-seed exit ran all 1,000
iterations on the CPU, 17 times as long, for the same times), then
``--oracle-refine-iters`` (default 100) of the refinement without the distance tie-breaker on every seed
(``Solver(refine_iters=..., refine_seeds=...)``), and keeps the best ``--oracle-top-k`` distinct solutions. Each of
them that is a success by the evaluation's rules (within the tolerances of the target, within the joint limits,
collision-free) is timed with TOPP-RA; the oracle is the smallest of these times, with its configuration.

The cache (``--oracle-cache``, default ``<out>/oracle.json``) is one JSON file::

    {"format": "warp-etaik-oracle", "version": 1,
     "settings": {...},                  # everything the oracle depends on but the instances
     "instances": {"0": {"q0": [...], "target": [...], "time": 1.87, "q": [...], "candidates": 12,
                         "valid": 9, "lbfgs_iterations": 180}, ...},
     "checksum": "<sha256 of settings and instances>"}

Entries are keyed by the instance's index and hold the instance itself (``q0`` and the relative ``target``), so a
cache is reused only for the same instances (instance ``i`` does not depend on ``--instances``: a larger run reuses
a smaller run's entries and adds the rest). The file is rewritten atomically after every solve, so an interrupted
run keeps its finished instances. A cache whose checksum does not match (a damaged or edited file), whose settings
differ from this run's, or whose entries are of other instances is refused with an error naming the cause, never
silently reused.
"""

from __future__ import annotations

import hashlib
import json
import math
import os

import numpy as np

from ..utils import json_safe, write_json

__all__ = ["EARLY_EXIT", "OracleCacheError", "oracle_settings", "oracle_times", "read_cache"]

FORMAT, VERSION = "warp-etaik-oracle", 1
#: Relative cost decrease per window below which the oracle's L-BFGS stops (``Solver(early_exit=...)``).
EARLY_EXIT = 1e-7
#: The oracle's seeds near each start (``Solver(local_seeds=..., local_radius=...)``), beside the Halton ones.
LOCAL_SEEDS, LOCAL_RADIUS = 0.5, 0.15
#: Joint-space distance [rad, max norm] beyond which two of the ``top_k`` solutions count as distinct.
DISTINCT = 0.05
#: The oracle's MPPI iterations (``Solver(mppi_iters=...)``), whatever ``--mppi-iters`` the rows run.
MPPI_ITERS = 4
#: Tolerance [-] of the instance check: a cache entry's ``q0`` and ``target`` against this run's.
_SAME = 1e-9


class OracleCacheError(ValueError):
    """An oracle cache that cannot be used: missing where required, damaged, or made for other settings or
    instances."""


def _sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _checksum(settings: dict, instances: dict) -> str:
    text = json.dumps(json_safe(dict(settings=settings, instances=instances)), sort_keys=True,
                      separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def oracle_model_path(system, cfg) -> str:
    """The checkpoint the oracle's MLP objective uses: ``--model``, else the system's bundled TOPP-RA model."""
    from ..time import bundled_model_path
    from .experiments import _model_path

    path = _model_path(cfg.model) if cfg.model else bundled_model_path(f"{system.name}-toppra")
    if path is None:
        raise ValueError(f"the oracle needs a time model for {system.name!r} (no --model, none bundled as "
                         f"assets/models/{system.name}-toppra.pt); pass --model or --no-oracle")
    return path


def oracle_settings(system, cfg, model_path: str) -> dict:
    """Everything an oracle entry depends on besides its instance (stored in, and checked against, the cache)."""
    return dict(system=system.name, system_hash=system.fingerprint()["hash"], objective="mlp",
                model=os.path.basename(model_path), model_sha256=_sha256_file(model_path),
                seeds=int(cfg.oracle_seeds), lbfgs_iters=int(cfg.oracle_iters), mppi_iters=MPPI_ITERS,
                early_exit=EARLY_EXIT, top_k=int(cfg.oracle_top_k), distinct_threshold=DISTINCT,
                local_seeds=LOCAL_SEEDS, local_radius=LOCAL_RADIUS,
                refine_iters=int(cfg.oracle_refine_iters), refine_regularization=0.0, graph=False,
                time_weight=float(cfg.time_weight), position_tolerance=float(cfg.position_tolerance),
                rotation_tolerance=float(cfg.rotation_tolerance), solver_seed=int(cfg.seed))


def read_cache(path: str, settings: dict) -> dict:
    """The entries of the cache at ``path`` (``{}`` when there is no file), keyed by instance index (int).

    Raises:
        OracleCacheError: the file is not an oracle cache, its checksum does not match its content, or it was made
            with other settings (the message names them).
    """
    if not os.path.exists(path):
        return {}
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise OracleCacheError(f"oracle cache {path} cannot be read ({e}); delete it to compute the oracle "
                               "again") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("version") != VERSION:
        raise OracleCacheError(f"{path} is not a version-{VERSION} oracle cache; delete it or choose another "
                               "--oracle-cache")
    old, entries = data.get("settings"), data.get("instances")
    if not isinstance(old, dict) or not isinstance(entries, dict) or data.get("checksum") != _checksum(old, entries):
        raise OracleCacheError(f"oracle cache {path} is damaged (its checksum does not match its content); delete "
                               "it to compute the oracle again")
    if old != json_safe(settings):
        diff = sorted(k for k in old.keys() | settings.keys() if old.get(k) != json_safe(settings).get(k))
        raise OracleCacheError(f"oracle cache {path} was made with other settings ({', '.join(diff)}); pass the "
                               "same oracle options, another --oracle-cache, or delete it to compute it again")
    return {int(k): v for k, v in entries.items()}


def _write_cache(path: str, settings: dict, entries: dict) -> None:
    inst = {str(k): entries[k] for k in sorted(entries)}
    inst = json_safe(inst)
    write_json(path, dict(format=FORMAT, version=VERSION, settings=json_safe(settings), instances=inst,
                          checksum=_checksum(json_safe(settings), inst)))


def _check_entry(path: str, i: int, e: dict, q0: np.ndarray, target: np.ndarray) -> None:
    try:
        same = (np.allclose(np.asarray(e["q0"], dtype=np.float64), q0, rtol=0.0, atol=_SAME)
                and np.allclose(np.asarray(e["target"], dtype=np.float64), target, rtol=0.0, atol=_SAME))
    except (KeyError, TypeError, ValueError):
        same = False
    if not same:
        raise OracleCacheError(f"oracle cache {path} holds other instances (instance {i} differs: another "
                               "experiment, --seed or instance settings); choose another --oracle-cache or delete it")


def _solve_chunk(system, solver, inst: dict, idx: np.ndarray, cfg) -> dict:
    """Oracle entries of the instances ``idx``: the best TOPP-RA time among the solve's top-k successful solutions."""
    from ..time import toppra_times

    q0, tgt = inst["q0"][idx], inst["target"][idx]
    r = solver.solve(tgt, q0, select="time", top_k=int(cfg.oracle_top_k), distinct_threshold=DISTINCT)
    sols = np.concatenate([r.q[:, None], r.solutions], axis=1)  # the time term's pick, then the top k
    ok = np.concatenate([r.success[:, None], r.solutions_success], axis=1)
    P, K, dof = sols.shape
    flat = sols.reshape(P * K, dof)
    ok = ok.reshape(-1) & system.within_limits(flat, tol=1e-5) & (system.min_distance(flat, device=cfg.device) >= 0)
    t = np.full(P * K, math.inf)
    if ok.any():
        t[ok] = toppra_times(np.repeat(q0, K, axis=0)[ok], flat[ok], system, workers=cfg.workers)
    t = np.where(np.isfinite(t), t, math.inf).reshape(P, K)
    ok = ok.reshape(P, K)
    out = {}
    for p, i in enumerate(idx):
        b = int(np.argmin(t[p]))
        found = bool(np.isfinite(t[p, b]))
        out[int(i)] = dict(q0=q0[p], target=tgt[p], time=float(t[p, b]) if found else None,
                           q=sols[p, b] if found else None, candidates=int(K),
                           valid=int(np.unique(np.round(sols[p][ok[p]], 9), axis=0).shape[0]),
                           lbfgs_iterations=int(r.info.get("lbfgs_iterations", -1)))
    return out


def oracle_times(system, inst: dict, cfg, log=print, bar=None) -> dict:
    """The oracle of the first ``cfg.instances`` instances (of the first ``cfg.oracle_instances`` where set): read
    from ``cfg.oracle_cache``, the missing ones solved and added (``cfg.oracle == "compute"``) or an
    :class:`OracleCacheError` (``"cached"``).

    Returns:
        ``dict(time=(instances,) [s] (NaN where no successful solution was found and past ``oracle_instances``),
        q=(instances, dof), settings, cache, instances (how many have an oracle entry), computed, lbfgs_iterations)``.
    """
    path = cfg.oracle_cache
    model_path = oracle_model_path(system, cfg)
    settings = oracle_settings(system, cfg, model_path)
    entries = read_cache(path, settings)
    n_all = int(cfg.instances)
    n = min(n_all, int(cfg.oracle_instances)) if cfg.oracle_instances is not None else n_all
    for i in range(n):
        if i in entries:
            _check_entry(path, i, entries[i], inst["q0"][i], inst["target"][i])
    missing = np.array([i for i in range(n) if i not in entries], dtype=np.int64)
    if len(missing) and cfg.oracle == "cached":
        what = "no oracle cache" if not entries and not os.path.exists(path) else \
            f"the oracle cache lacks {len(missing)} of the {n} instances"
        raise OracleCacheError(f"--oracle cached: {what} at {path}; compute it with --oracle compute (the same "
                               "oracle options), point --oracle-cache at one, or pass --no-oracle")
    if len(missing):
        from .. import Solver, Weights
        from ..time import TimeModel
        from ..utils import torch_threads

        log(f"  oracle: {len(missing)} of {n} instances to solve ({cfg.oracle_seeds} seeds, up to "
            f"{cfg.oracle_iters} iterations, then {cfg.oracle_refine_iters} refining) -> {path}")
        model = TimeModel.load(model_path, system=system)
        solver = Solver(system, objective="mlp", time_model=model, num_seeds=int(cfg.oracle_seeds),
                        mppi_iters=MPPI_ITERS, lbfgs_iters=int(cfg.oracle_iters), early_exit=EARLY_EXIT,
                        use_graph=False,  # eager: the early exit stops the solve (a torch graph runs every iteration)
                        fused=False,  # staged on every device: the solve stops once no instance's best seed improves
                        local_seeds=LOCAL_SEEDS, local_radius=LOCAL_RADIUS,
                        refine_iters=int(cfg.oracle_refine_iters), refine_regularization=0.0,
                        refine_seeds=int(cfg.oracle_seeds),  # every seed refined, not only each instance's best
                        weights=Weights().with_(time=cfg.time_weight), device=cfg.device, seed=cfg.seed,
                        include_start=True, position_tolerance=cfg.position_tolerance,
                        rotation_tolerance=cfg.rotation_tolerance)
        chunk = max(1, min(len(missing), cfg.max_rows // int(cfg.oracle_seeds)))
        if bar is not None and not bar.disable:
            bar.total = (bar.total or 0) + math.ceil(len(missing) / chunk)
            bar.refresh()
        for a in range(0, len(missing), chunk):
            idx = missing[a:a + chunk]
            if bar is not None:
                bar.set_postfix_str(f"instances {idx[0]}-{idx[-1]}")
            with torch_threads(cfg.threads, rows=len(idx) * int(cfg.oracle_seeds)):
                entries.update(_solve_chunk(system, solver, inst, idx, cfg))
            _write_cache(path, settings, entries)  # finished instances survive an interruption
            if bar is not None:
                bar.update(1)
    t, q = np.full(n_all, math.nan), np.full((n_all, system.dof), math.nan)
    for i in range(n):
        if entries[i]["time"] is not None:
            t[i], q[i] = entries[i]["time"], entries[i]["q"]
    return dict(time=t, q=q, settings=settings, cache=path, instances=n, computed=int(len(missing)),
                lbfgs_iterations=[int(entries[i].get("lbfgs_iterations", -1)) for i in range(n)])
