"""A data set's files: sharded ``.npz`` pairs and labels written atomically, ``meta.json`` with SHA-256 checksums,
and their checked loading (:func:`load_dataset`, :func:`load_rank_set`).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os

import numpy as np

from ..utils import atomic_write

__all__ = ["DATASET_FORMAT", "load_dataset", "load_rank_set", "system_from_meta"]


DATASET_FORMAT = "warp_etaik.dataset"


_FORMAT_VERSION = 2  # 2: per-file SHA-256 checksums in meta.json


_META = "meta.json"


_RANK = "rank.npz"


def _write_json(path: str, data: dict) -> None:
    atomic_write(path, lambda f: f.write(json.dumps(data, indent=1, sort_keys=True) + "\n"), mode="w")


def _write_npz(path: str, arrays: dict) -> str:
    """Write ``arrays`` as an ``.npz`` file atomically; returns the SHA-256 of the bytes written."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    atomic_write(path, lambda f: f.write(data))
    return hashlib.sha256(data).hexdigest()


def _shard_path(folder: str, index: int) -> str:
    return os.path.join(folder, f"shard-{index:05d}.npz")


def _shard_count(index: int, pairs: int, shard_size: int) -> int:
    return max(0, min(shard_size, pairs - index * shard_size))


def _remove_stale_temps(folder: str) -> None:
    for name in os.listdir(folder):
        if name.startswith(".") and name.endswith(".tmp"):
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(folder, name))


def _read_meta(folder: str) -> dict | None:
    path = os.path.join(folder, _META)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        try:
            meta = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
    if meta.get("format") != DATASET_FORMAT:
        raise ValueError(f"{path}: not a warp_etaik data set (format {meta.get('format')!r})")
    return meta


def _read_npz(path: str, *, dof: int | None) -> tuple[dict, str]:
    """Every member of a shard or rank file, read in full (a zip CRC error anywhere raises), its joint arrays
    (``q0``/``q1`` or ``starts``/``goals``) of ``dof`` joints and a shard's ``q0``/``q1`` of ``len(t)`` rows;
    and the SHA-256 of the file's bytes."""
    with open(path, "rb") as f:
        raw = f.read()
    with np.load(io.BytesIO(raw)) as z:
        data = {k: z[k] for k in z.files}
    if "t" not in data:
        raise ValueError("it has no 't' array")
    for k in ("q0", "q1", "starts", "goals"):
        if k in data and dof is not None and data[k].shape[-1] != dof:
            raise ValueError(f"{k} has {data[k].shape[-1]} joints, the data set {dof}")
    for k in ("q0", "q1"):
        if k in data and data[k].shape[:-1] != data["t"].shape:
            raise ValueError(f"{k} has {data[k].shape[0]} rows, t {data['t'].shape[0]}")
    return data, hashlib.sha256(raw).hexdigest()


#: Slack of the joint-limit check on stored (float32) configurations [rad].
_LIMIT_SLACK = 1e-5


def _check_content(data: dict, meta: dict) -> None:
    """Raise ``ValueError`` unless the configurations of a shard or rank file are finite and within the data
    set's joint limits, and its times finite and non-negative (what a labeller may return)."""
    lo = np.asarray(meta["limits"]["lower"], dtype=np.float64) - _LIMIT_SLACK
    hi = np.asarray(meta["limits"]["upper"], dtype=np.float64) + _LIMIT_SLACK
    for k in ("q0", "q1", "starts", "goals"):
        if k not in data:
            continue
        q = np.asarray(data[k], dtype=np.float64).reshape(-1, lo.shape[0])
        bad = ~np.all(np.isfinite(q) & (q >= lo) & (q <= hi), axis=1)
        if bad.any():
            raise ValueError(f"{int(bad.sum())} rows of {k} are not finite or outside the joint limits "
                             f"(first at row {int(np.argmax(bad))})")
    t = np.asarray(data["t"], dtype=np.float64).reshape(-1)
    bad = ~(np.isfinite(t) & (t >= 0.0))
    if bad.any():
        raise ValueError(f"{int(bad.sum())} times t are not finite or negative (first at row {int(np.argmax(bad))}, "
                         f"{t[np.argmax(bad)]})")


def _load_checked(path: str, folder: str, meta: dict, sha256: str | None) -> dict:
    """A shard or rank file for readers of a data set: it must be readable, match its checksum ``sha256``
    from ``meta.json`` and pass :func:`_check_content`; anything else is a ValueError that names the file."""
    redo = f"rerun the `warp-etaik dataset` command that built {folder} to regenerate it"
    try:
        data, digest = _read_npz(path, dof=int(meta["system"]["dof"]))
    except Exception as e:  # noqa: BLE001 - zip, pickle and shape errors alike
        raise ValueError(f"{path} is damaged ({type(e).__name__}: {e}); {redo}") from None
    if sha256 is None:
        raise ValueError(f"{path}: {_META} keeps no checksum for it (a data set written before checksums were "
                         f"kept, or a file added by hand); rerun the `warp-etaik dataset` command that built {folder} "
                         "to verify the files and record their checksums")
    if digest != sha256:
        raise ValueError(f"{path} does not match its checksum in {_META} (it was changed or replaced after it was "
                         f"written); {redo}")
    try:
        _check_content(data, meta)
    except ValueError as e:
        raise ValueError(f"{path}: {e}; {redo}") from None
    return data


def load_dataset(folder: str, *, columns: bool = False, allow_incomplete: bool = False, drop_failed: bool = True):
    """Read a data set folder.

    Args:
        folder: Data-set folder written by :func:`build_dataset`.
        columns: Also return the extra per-pair columns as a fifth item (dict of arrays).
        allow_incomplete: Read an unfinished data set (only the shards written so far).
        drop_failed: Leave out pairs whose label method failed (a ``plan_success`` column that is
            False: no collision-free path was found, so the label is not a real execution time).

    Returns:
        ``(q0, q1, t, meta)``: (N, dof) float32 [rad], (N, dof) float32 [rad], (N,) float64 [s]
        and the ``meta.json`` dict; with ``columns=True``, ``(q0, q1, t, meta, extra)``.

    Raises:
        ValueError: if the folder is not a data set, is incomplete (unless allowed), or a
            shard is missing, has the wrong number of pairs, does not match its checksum in
            ``meta.json`` (changed or replaced since it was written), or holds non-finite
            values, configurations outside the joint limits or negative times. The message
            names the file.
    """
    meta = _read_meta(folder)
    if meta is None:
        raise ValueError(f"{folder} is not a data set (no {_META}); build one with `warp-etaik dataset`")
    if not meta.get("complete") and not allow_incomplete:
        raise ValueError(f"{folder} is incomplete ({meta.get('pairs_done', 0)} of {meta['pairs']} pairs); "
                         "resume it by rerunning the same `warp-etaik dataset` command")
    if meta.get("complete") and sorted(meta["shards"]) != [f"{i:05d}" for i in range(int(meta["num_shards"]))]:
        raise ValueError(f"{os.path.join(folder, _META)} lists the shards {sorted(meta['shards'])}, not the "
                         f"{meta['num_shards']} of a complete set; rerun the `warp-etaik dataset` command")
    parts: dict[str, list] = {}
    for key in sorted(meta["shards"]):
        path = _shard_path(folder, int(key))
        z = _load_checked(path, folder, meta, meta["shards"][key].get("sha256"))
        if int(z["t"].shape[0]) != int(meta["shards"][key]["count"]):
            raise ValueError(f"{path} has {z['t'].shape[0]} pairs, meta.json says {meta['shards'][key]['count']}")
        for name, v in z.items():
            parts.setdefault(name, []).append(v)
    if not parts:
        dof = int(meta["system"]["dof"])
        return np.zeros((0, dof), np.float32), np.zeros((0, dof), np.float32), np.zeros(0), meta
    data = {k: np.concatenate(v) for k, v in parts.items()}
    if drop_failed and "plan_success" in data:  # pairs the collision-free planner could not solve
        keep = data["plan_success"].astype(bool)
        data = {k: v[keep] for k, v in data.items()}
    q0, q1, t = data.pop("q0"), data.pop("q1"), data.pop("t")
    return (q0, q1, t, meta, data) if columns else (q0, q1, t, meta)


def load_rank_set(folder: str, *, columns: bool = False):
    """The held-out same-start groups of a data set, or ``None`` if it has none.

    Args:
        folder: Data-set folder.
        columns: Also return the labeller's extra columns (e.g. ``straight_free``, ``plan_success``
            of collision-free planner labels) as a fourth item, a dict of (S, G, ...) arrays (empty for
            rank sets written before they were stored).

    Returns:
        ``(starts, goals, t)``: (S, dof) [rad], (S, G, dof) [rad], (S, G) [s]; with ``columns=True``
        ``(starts, goals, t, extra)``.

    Raises:
        ValueError: as :func:`load_dataset` for the file ``rank.npz``.
    """
    path = os.path.join(folder, _RANK)
    if not os.path.exists(path):
        return None
    meta = _read_meta(folder)
    if meta is None:
        raise ValueError(f"{folder} is not a data set (no {_META}); build one with `warp-etaik dataset`")
    z = _load_checked(path, folder, meta, (meta.get("rank_set") or {}).get("sha256"))
    out = z.pop("starts"), z.pop("goals"), z.pop("t")
    return (*out, z) if columns else out


def system_from_meta(meta: dict):
    """Load the system a data set was made for and check that it is still the same.

    Raises:
        ValueError: if it cannot be loaded or its fingerprint changed since the data set was made.
    """
    from .. import load_system

    source = meta.get("system_source") or meta["system"]["name"]
    system = load_system(source, enable=tuple(meta.get("enable", ())))
    fp, then = system.fingerprint(), meta["system"]
    # Straight-line labels depend on kinematics and limits only; collision-aware labels also on the
    # collision model (the system hash covers spheres and obstacles).
    keys = ("dof", "reference", "tool") + (("hash",) if meta["labels"]["method"] == "trajopt" else ())
    changed = [k for k in keys if fp.get(k) != then.get(k)]
    if changed:
        raise ValueError(f"system {source!r} changed since the data set was made (differs in {', '.join(changed)})")
    return system
