"""Benchmark: the fused tile kernel of the time MLP (kernels/mlp_tile.py) against torch's network_with_input_grad.

    python tools/bench_mlp_tile.py --device cuda:0 --out results/mlp_tile
    python tools/bench_mlp_tile.py --device cpu --rows 80            # smoke test, no graphs

Both sides compute the network value ``y`` (B,) and ``dy/dx`` (B, 6 dof) of a :class:`TimeModel` (default: a
random 13-DoF model, width 256, depth 5, silu; ``--model PATH`` loads a checkpoint instead) for random features
``x`` in [-1, 1]:

- ``torch``: ``TimeModel.network_with_input_grad`` in float32 with ``torch.backends.cuda.matmul.allow_tf32 = True``
  (TF32 tensor cores, as ``TimeTermMLP`` runs it on CUDA), captured in ``torch.cuda.graph``;
  ``--torch-fp32`` adds a row with TF32 off;
- ``tile ROWSxCHUNKxBLOCK[-nopf][-lbN]``: one ``wp.launch_tiled`` of the fused kernel (rows per block, weight
  K-chunk, threads per block; ``-nopf`` without the register prefetch of the next weight chunk, ``-lbN`` with
  ``__launch_bounds__(BLOCK, N)``), ``--precision tf32`` (default) or ``fp32`` products, captured with
  ``wp.ScopedCapture`` and replayed with ``wp.capture_launch``.

Timing on CUDA: after warm-up, a sample is ``--calls`` graph replays issued back to back between two CUDA events
(per call = elapsed / calls, so the host's launch cost is hidden when the GPU is the bottleneck), and the table
shows the median per-call time over ``--trials`` samples; ``single_us`` is the median of single replays each
between its own events and synchronised (what one isolated call costs, launch included). On the CPU: median
wall time of direct calls (no graphs). All tile configurations are compiled first, in parallel
(``wp.force_load``), and the compile time is reported.

Correctness: every row reports the max abs difference of ``y`` and ``dy/dx`` against the torch float32 result
and, for the first ``--check-rows`` rows, against a float64 torch reference on the same device.

Prints device, driver and versions with the table; ``--out DIR`` writes ``bench_mlp_tile.json`` there.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_kernels  # noqa: E402  (tools/ beside this script)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)


def parse_config(s: str) -> dict:
    """``ROWSxCHUNKxBLOCK[-nopf][-lbN]`` -> TileMLP keyword arguments."""
    head, *flags = s.split("-")
    rows, chunk, block = (int(v) for v in head.split("x"))
    cfg = dict(rows=rows, chunk=chunk, block_dim=block, prefetch=True, min_blocks=0)
    for f in flags:
        if f == "nopf":
            cfg["prefetch"] = False
        elif f.startswith("lb"):
            cfg["min_blocks"] = int(f[2:])
        else:
            raise ValueError(f"unknown flag {f!r} in config {s!r}")
    return cfg


def versions() -> dict:
    """bench_kernels.py's versions, plus whether Warp has MathDx (cuBLASDx for ``tile_matmul``) and its CUDA toolkit."""
    import warp as wp

    out = bench_kernels.versions()
    try:
        out["warp_mathdx"] = bool(wp._src.context.runtime.core.wp_is_mathdx_enabled())
    except Exception:  # noqa: BLE001 - private API, informational only
        out["warp_mathdx"] = None
    try:
        out["warp_cuda_toolkit"] = ".".join(str(v) for v in wp._src.context.runtime.toolkit_version)
    except Exception:  # noqa: BLE001
        out["warp_cuda_toolkit"] = None
    return out


def device_info(dev) -> dict:
    """bench_kernels.py's device description, plus the architecture and SM count of a GPU."""
    d = bench_kernels.device_info(dev)
    if dev.is_cuda:
        d.update(arch=f"sm_{dev.arch}", sm_count=getattr(dev, "sm_count", None))
    return d


def make_model(spec: str, dof: int, width: int, depth: int, activation: str, seed: int):
    import torch

    from warp_etaik._src.time.time_model import TimeModel

    if spec != "random":
        return TimeModel.load(spec)
    torch.manual_seed(seed)
    return TimeModel(dof, width=width, depth=depth, activation=activation)


# ----------------------------------------------------------------------------- timing
def time_cuda(replay, record, elapsed_ms, sync, calls: int, trials: int, warmup: int = 3) -> dict:
    """Median per-call time [us] of ``replay`` (back to back, ``calls`` per sample) and of single replays."""
    for _ in range(warmup):
        replay()
    sync()
    per_call, single = [], []
    for _ in range(trials):
        e0, e1 = record(), None
        for _ in range(calls):
            replay()
        e1 = record()
        sync()
        per_call.append(1e3 * elapsed_ms(e0, e1) / calls)
    for _ in range(trials):
        e0 = record()
        replay()
        e1 = record()
        sync()
        single.append(1e3 * elapsed_ms(e0, e1))
    return dict(us=statistics.median(per_call), single_us=statistics.median(single), min_us=min(per_call),
                calls=calls, trials=trials)


def time_cpu(fn, trials: int, warmup: int = 2) -> dict:
    for _ in range(warmup):
        fn()
    t = []
    for _ in range(trials):
        t0 = time.perf_counter()
        fn()
        t.append(1e6 * (time.perf_counter() - t0))
    return dict(us=statistics.median(t), single_us=statistics.median(t), min_us=min(t), calls=1, trials=trials)


def calls_for(us_estimate: float, min_sample_ms: float, cap: int = 200) -> int:
    return int(max(1, min(cap, round(1e3 * min_sample_ms / max(us_estimate, 1.0)))))


# ----------------------------------------------------------------------------- main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--rows", type=int, nargs="+", default=[80, 8000, 200000])
    p.add_argument("--configs", nargs="+", default=None,
                   help="tile configurations ROWSxCHUNKxBLOCK[-nopf][-lbN] (default: a CUDA sweep, or 16x32x64 "
                        "on the CPU)")
    p.add_argument("--precision", choices=["tf32", "fp32"], default="tf32", help="tile products (CUDA)")
    p.add_argument("--model", default="random", help="'random' or a TimeModel checkpoint path")
    p.add_argument("--dof", type=int, default=13)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--depth", type=int, default=5)
    p.add_argument("--activation", default="silu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=25)
    p.add_argument("--min-sample-ms", type=float, default=5.0, help="back-to-back replays per sample (CUDA)")
    p.add_argument("--check-rows", type=int, default=4096, help="rows compared with a float64 reference")
    p.add_argument("--torch-fp32", action="store_true", help="also time torch with TF32 off")
    p.add_argument("--compile-workers", type=int, default=8)
    p.add_argument("--out", default=None, help="folder for bench_mlp_tile.json")
    a = p.parse_args(argv)

    import torch
    import warp as wp

    wp.init()  # (not quiet: Warp's module-load lines report each configuration's compile time)
    from warp_etaik.kernels import mlp_tile

    dev = wp.get_device(a.device)
    cuda = dev.is_cuda
    TORCH = "torch tf32" if cuda else "torch"  # the baseline row (TF32 matmuls on CUDA; float32 on the CPU)
    tdev = torch.device(wp.device_to_torch(dev))
    configs = a.configs or (["16x32x256-nopf", "32x32x256-nopf", "32x32x256", "64x32x256-nopf", "32x32x256-nopf-lb2"]
                            if cuda else ["16x32x64"])
    model = make_model(a.model, a.dof, a.width, a.depth, a.activation, a.seed).to(tdev).eval().float()
    n_in = 6 * model.dof
    info = dict(device=device_info(dev), versions=versions(), date=time.strftime("%Y-%m-%d %H:%M"),
                model=dict(spec=a.model, dof=model.dof, n_in=n_in, width=model.width, depth=model.depth,
                           activation=model.activation),
                precision=a.precision if cuda else "fp32", args=vars(a), compile={}, rows=[])
    v = info["versions"]
    print(f"Device: {info['device'].get('nvidia_smi', info['device']['name'])} | {info['device']['name']}")
    print(f"warp {v['warp']} (mathdx {v['warp_mathdx']}, CUDA toolkit {v['warp_cuda_toolkit']}), torch {v['torch']} "
          f"(CUDA {v['torch_cuda']}), python {v['python']}")
    print(f"model: {info['model']}; tile precision {info['precision']}")

    def save_json():
        if a.out:
            os.makedirs(a.out, exist_ok=True)
            with open(os.path.join(a.out, "bench_mlp_tile.json"), "w") as f:
                json.dump(info, f, indent=1)

    # ------------------------------------------------------------------ build + compile all tile configs
    tiles = {}
    for name in configs:
        try:
            cfg = parse_config(name)
            tm = mlp_tile.TileMLP(model, dev, precision=a.precision if cuda else "fp32", **cfg)
            tiles[name] = tm
            info["compile"][name] = dict(cfg, shared_bytes=tm.shared_bytes)
        except Exception as e:  # noqa: BLE001 - report and go on with the others
            info["compile"][name] = dict(error=f"{type(e).__name__}: {e}")
            print(f"config {name}: {e}")
    # two phases: first one build per GEMM shape set (rows, chunk, block_dim) in parallel, then the rest, which
    # find those cuBLASDx LTOs in Warp's LTO cache instead of generating the same ones concurrently
    first, rest, seen = [], [], set()
    for tm in tiles.values():
        shape = (tm.rows, tm.chunk, tm.block_dim)
        (rest if shape in seen else first).append(tm)
        seen.add(shape)
    t0 = time.perf_counter()
    for phase in (first, rest):
        by_block: dict[int, list] = {}
        for tm in phase:
            by_block.setdefault(tm.block_dim, []).append(tm.kernel.module)
        for bd, mods in by_block.items():
            try:
                wp.force_load(device=dev, modules=mods, block_dim=bd, max_workers=a.compile_workers)
            except Exception as e:  # noqa: BLE001 - report; a failing configuration errors again on first use
                print(f"parallel compile (block_dim {bd}) failed: {type(e).__name__}: {e}; "
                      "each configuration compiles on first use instead")
    compile_s = time.perf_counter() - t0
    info["compile_s"] = compile_s
    print(f"compiled {len(tiles)} tile configuration(s) in {compile_s:.1f} s "
          f"({a.compile_workers} workers; Warp cache {wp.config.kernel_cache_dir})")
    save_json()

    # ------------------------------------------------------------------ per batch size
    if cuda:
        wstream = wp.get_stream(dev)

        def w_record():
            e = wp.Event(dev, enable_timing=True)
            wstream.record_event(e)
            return e

        def t_record():
            e = torch.cuda.Event(enable_timing=True)
            e.record()
            return e

    header = (f"{'rows':>7} {'method':<22} {'us/call':>9} {'single':>9} {'vs torch':>8} {'max|dy|':>9} "
              f"{'max|ddx|':>9} {'err64 y':>9} {'err64 dx':>9}")
    print(header)
    lines = [header]
    gen = torch.Generator(device="cpu").manual_seed(a.seed + 1)
    for rows in a.rows:
        x_cpu = torch.rand(rows, n_in, generator=gen) * 2.0 - 1.0
        x_t = x_cpu.to(tdev)
        x_w = wp.from_torch(x_t.contiguous())
        k = min(rows, a.check_rows)
        with torch.no_grad():
            m64 = type(model)(model.dof, width=model.width, depth=model.depth, activation=model.activation)
            m64.load_state_dict(model.state_dict())
            m64 = m64.to(tdev).double()
            y64, g64 = m64.network_with_input_grad(x_t[:k].double())
            del m64
        results = {}

        # ---- torch
        for label, tf32 in [(TORCH, True)] + ([("torch fp32", False)] if a.torch_fp32 and cuda else []):
            old = torch.backends.cuda.matmul.allow_tf32
            torch.backends.cuda.matmul.allow_tf32 = tf32 if cuda else old
            try:
                if cuda:
                    s = torch.cuda.Stream()
                    s.wait_stream(torch.cuda.current_stream())
                    with torch.cuda.stream(s):
                        for _ in range(3):
                            model.network_with_input_grad(x_t)
                    torch.cuda.current_stream().wait_stream(s)
                    graph = torch.cuda.CUDAGraph()
                    with torch.cuda.graph(graph):
                        yt, gt = model.network_with_input_grad(x_t)
                    graph.replay()
                    torch.cuda.synchronize()
                    est = time_cuda(graph.replay, t_record, lambda e0, e1: e0.elapsed_time(e1),
                                    torch.cuda.synchronize, 1, 3)["us"]
                    r = time_cuda(graph.replay, t_record, lambda e0, e1: e0.elapsed_time(e1),
                                  torch.cuda.synchronize, calls_for(est, a.min_sample_ms), a.trials)
                else:
                    out = {}

                    def run_torch(out=out, x_t=x_t):
                        out["y"], out["g"] = model.network_with_input_grad(x_t)

                    r = time_cpu(run_torch, a.trials)
                    yt, gt = out["y"], out["g"]
                r["y"], r["g"] = yt.detach().clone(), gt.detach().clone()
                results[label] = r
                if cuda:
                    del graph
            finally:
                torch.backends.cuda.matmul.allow_tf32 = old
        ref_y, ref_g = results[TORCH]["y"], results[TORCH]["g"]

        # ---- tile configurations
        for name, tm in tiles.items():
            label = f"tile {name}"
            try:
                y_w = wp.zeros(rows, dtype=wp.float32, device=dev)
                g_w = wp.zeros((rows, n_in), dtype=wp.float32, device=dev)
                tm(x_w, y_w, g_w)  # allocates the scratch buffer for this batch size, outside the capture
                wp.synchronize_device(dev)
                if cuda:
                    with wp.ScopedCapture(device=dev, force_module_load=False) as cap:  # (loaded above)
                        tm(x_w, y_w, g_w)
                    graph = cap.graph

                    def replay(graph=graph):
                        wp.capture_launch(graph)

                    est = time_cuda(replay, w_record, wp.get_event_elapsed_time, lambda: wp.synchronize_device(dev),
                                    1, 3)["us"]
                    r = time_cuda(replay, w_record, wp.get_event_elapsed_time, lambda: wp.synchronize_device(dev),
                                  calls_for(est, a.min_sample_ms), a.trials)
                else:
                    r = time_cpu(lambda tm=tm, x_w=x_w, y_w=y_w, g_w=g_w: tm(x_w, y_w, g_w), a.trials)
                wp.synchronize_device(dev)
                r["y"], r["g"] = wp.to_torch(y_w).clone(), wp.to_torch(g_w).clone()
                results[label] = r
            except Exception as e:  # noqa: BLE001 - report and go on
                results[label] = dict(error=f"{type(e).__name__}: {e}")
            finally:
                tm._save.pop(rows, None)  # free the scratch buffer of this size

        # ---- table rows
        t_ref = results[TORCH]["us"]
        for label, r in results.items():
            row = dict(rows=rows, method=label)
            if "error" in r:
                row["error"] = r["error"]
                line = f"{rows:>7} {label:<22} ERROR {r['error']}"
            else:
                y, g = r.pop("y"), r.pop("g")
                row.update(r)
                row["max_abs_dy_vs_torch"] = float((y - ref_y).abs().max())
                row["max_abs_ddx_vs_torch"] = float((g - ref_g).abs().max())
                row["max_abs_err64_y"] = float((y[:k].double() - y64).abs().max())
                row["max_abs_err64_dx"] = float((g[:k].double() - g64).abs().max())
                row["scale_y"], row["scale_dx"] = float(y64.abs().max()), float(g64.abs().max())
                row["speedup_vs_torch"] = t_ref / r["us"]
                line = (f"{rows:>7} {label:<22} {r['us']:>9.1f} {r['single_us']:>9.1f} {t_ref / r['us']:>7.2f}x "
                        f"{row['max_abs_dy_vs_torch']:>9.2e} {row['max_abs_ddx_vs_torch']:>9.2e} "
                        f"{row['max_abs_err64_y']:>9.2e} {row['max_abs_err64_dx']:>9.2e}")
            info["rows"].append(row)
            lines.append(line)
            print(line, flush=True)
        save_json()
        del x_t, x_w, results
        if cuda:
            torch.cuda.empty_cache()

    print()
    print(f"scales (max |.| of the float64 reference at the last size): y {info['rows'][-1].get('scale_y', 0):.3g}, "
          f"dx {info['rows'][-1].get('scale_dx', 0):.3g}")
    if a.out:
        print(f"wrote {os.path.join(a.out, 'bench_mlp_tile.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
