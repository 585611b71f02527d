"""Timing for ``tools/bench_kernels.py``: the environment it records, the timer, the card's ceilings, graph capture.

``versions`` and ``device_info`` describe the run (package versions, device, driver); ``measure`` times a
zero-argument callable (``latency``: the median of single synchronized calls; ``median``: back-to-back calls
per sample, see ``tools/bench_kernels.py``); ``measure_ceilings`` measures the device copy bandwidth and the
fp32 (and tf32) matmul rate the floor fractions are of; ``capture_warp`` and ``capture_torch`` turn an
operation into a CUDA-graph replay.
"""

from __future__ import annotations

import math
import os
import platform
import shutil
import statistics
import subprocess
import time
from collections.abc import Callable

import numpy as np


# ----------------------------------------------------------------------------- environment
def versions() -> dict:
    from importlib import metadata

    import newton
    import torch
    import warp as wp

    import warp_etaik

    out = dict(warp=wp.__version__, newton=newton.__version__, torch=torch.__version__, numpy=np.__version__,
               warp_etaik=warp_etaik.__version__, python=platform.python_version(),
               torch_cuda=torch.version.cuda)
    try:
        out["pytorch_kinematics"] = metadata.version("pytorch_kinematics")
    except metadata.PackageNotFoundError:
        out["pytorch_kinematics"] = None
    return out


def device_info(dev) -> dict:
    d = dict(name=f"cpu ({platform.processor() or platform.machine()})", cpu_count=os.cpu_count())
    if dev.is_cuda:
        d["name"] = f"{dev.name} ({dev.alias})"
        if shutil.which("nvidia-smi"):
            try:
                out = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total,clocks.max.sm",
                                      "--format=csv,noheader"], capture_output=True, text=True, timeout=30).stdout
                d["nvidia_smi"] = out.strip()
                d["driver"] = out.split(",")[1].strip() if "," in out else None
            except (OSError, subprocess.SubprocessError) as e:
                d["nvidia_smi"] = f"failed: {e}"
    return d


def sync(dev) -> None:
    import warp as wp

    wp.synchronize_device(dev)


def measure(fn: Callable[[], None], dev, repeats: int, warmup: int, min_sample_s: float) -> dict:
    """Median times of ``fn`` (see the module docstring)."""
    for _ in range(warmup):
        fn()
    sync(dev)
    lat = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        sync(dev)
        lat.append(time.perf_counter() - t)
    lat_med = statistics.median(lat)
    per_call, calls = lat_med, 1
    if min_sample_s > 0 and lat_med < min_sample_s:
        calls = int(min(2000, math.ceil(min_sample_s / max(lat_med, 1e-7))))
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(calls):
                fn()
            sync(dev)
            ts.append((time.perf_counter() - t) / calls)
        per_call = statistics.median(ts)
    return dict(median_ms=1e3 * per_call, latency_ms=1e3 * lat_med, latency_min_ms=1e3 * min(lat),
                latency_max_ms=1e3 * max(lat), samples=repeats, calls_per_sample=calls)


# ----------------------------------------------------------------------------- ceilings
def measure_ceilings(dev, tdev: str) -> dict:
    """Device copy bandwidth (read + write bytes / s) and matmul FLOP rate, same run (best of several runs)."""
    if not dev.is_cuda:
        n = 1 << 25  # 128 MiB float32
        a, b = np.ones(n, dtype=np.float32), np.empty(n, dtype=np.float32)
        np.copyto(b, a)
        ts = []
        for _ in range(10):
            t = time.perf_counter()
            np.copyto(b, a)
            ts.append(time.perf_counter() - t)
        bw = 2 * 4 * n / min(ts)
        m = 2048
        x = np.random.default_rng(0).standard_normal((m, m)).astype(np.float32)
        x @ x
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            x @ x
            ts.append(time.perf_counter() - t)
        fl = 2 * m ** 3 / min(ts)
        return dict(copy_bytes_per_s=bw, fp32_flops=fl, tf32_flops=None, fp16_flops=None,
                    how=f"numpy copy of {4 * n >> 20} MiB (read + write), numpy {m}^3 float32 matmul (BLAS, all "
                        "cores); Warp's CPU kernels use one core")
    import torch

    n = 1 << 28  # 1 GiB float32
    a = torch.ones(n, device=tdev)
    b = torch.empty_like(a)

    def timed(f, reps, *fargs):
        f(*fargs)
        torch.cuda.synchronize(tdev)
        ev = [(torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)) for _ in range(reps)]
        for e0, e1 in ev:
            e0.record()
            f(*fargs)
            e1.record()
        torch.cuda.synchronize(tdev)
        return min(e0.elapsed_time(e1) * 1e-3 for e0, e1 in ev)  # the ceiling: best of the runs

    bw = 2 * 4 * n / timed(b.copy_, 20, a)
    del a, b
    m = 8192
    x = torch.randn(m, m, device=tdev)
    y = torch.randn(m, m, device=tdev)
    old = torch.backends.cuda.matmul.allow_tf32
    try:
        torch.backends.cuda.matmul.allow_tf32 = False
        fp32 = 2 * m ** 3 / timed(torch.matmul, 10, x, y)
        torch.backends.cuda.matmul.allow_tf32 = True
        tf32 = 2 * m ** 3 / timed(torch.matmul, 10, x, y)
    finally:
        torch.backends.cuda.matmul.allow_tf32 = old
    xh, yh = x.half(), y.half()
    fp16 = 2 * m ** 3 / timed(torch.matmul, 10, xh, yh)
    del x, y, xh, yh
    torch.cuda.empty_cache()
    return dict(copy_bytes_per_s=bw, fp32_flops=fp32, tf32_flops=tf32, fp16_flops=fp16,
                how=f"torch device-to-device copy of 1 GiB (read + write), torch {m}^3 matmul fp32 (tf32 off), "
                    "tf32 and fp16; fractions below are of the copy bandwidth, of the fp32 rate and, for solves "
                    "with the time network, of the rate at the network's precision")


# ----------------------------------------------------------------------------- graph capture
def capture_warp(fn, dev):
    """Capture the Warp launches of ``fn`` in a CUDA graph; returns the replay callable."""
    import warp as wp

    with wp.ScopedCapture(device=dev, force_module_load=False) as cap:
        fn()
    graph = cap.graph
    return lambda: wp.capture_launch(graph)


def capture_torch(fn, dev):
    """Capture ``fn`` (torch and Warp work) with ``torch.cuda.graph``, Warp on the capturing stream."""
    import torch
    import warp as wp

    tdev = torch.device(wp.device_to_torch(dev))
    s = torch.cuda.Stream(device=tdev)
    ws = wp.stream_from_torch(s)
    s.wait_stream(torch.cuda.current_stream(tdev))
    with wp.ScopedStream(ws), torch.cuda.stream(s):
        for _ in range(3):
            fn()
    torch.cuda.current_stream(tdev).wait_stream(s)
    g = torch.cuda.CUDAGraph()
    with wp.ScopedStream(ws), torch.cuda.graph(g, stream=s, capture_error_mode="thread_local"):
        fn()
    keep = (s, ws, g)
    return lambda: keep[2].replay()
