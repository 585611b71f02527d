"""Microbenchmark: the fused solve's network (``kernels/mlp_block.py``) alone, cycles of one call in a block.

    python tools/bench_mlp_block.py --device cuda:0 --rows 5 16 --chunks 128 64 --blocks 1 132 --out DIR
    python tools/bench_mlp_block.py --device cpu --rows 5 --chunks 64 --reps 1      # correctness only

Builds ``mlp_rows_func`` for the bundled network's shape (13 joints: 78 features, width 256, depth 4, silu; random
weights of the same scale) and launches a kernel in which every block calls it ``--reps`` times on its own ``n``
rows (``--rows``: 5 is a 20-seed solve's start and 4 trials, 16 a full tile) between two reads of the SM's cycle
counter, value and gradient (``--value-only`` adds the value-only calls). ``--chunks`` are the weight rows of a
chunk of the weight stream (the block's buffer holds two), ``--blocks`` how many blocks run at once (132: one an
SM of an H100, all streaming the same weights from L2). The table: median cycles a call over the blocks, the
microseconds at the measured clock, the products' FLOP a cycle, and the values' largest error relative to a float64
numpy forward pass of the same (half-precision) weights. ``--out DIR`` writes ``bench_mlp_block.json``.

On the fused solve's profile (``tools/profile_fused.py``) the network's share of an evaluation is this call plus the
features and the output; the rest of the fused kernel's registers and shared memory are absent here.
"""


import argparse
import json
import os
import sys

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warp_etaik.kernels.lbfgs import block_barrier  # noqa: E402
from warp_etaik.kernels.mlp_block import input_chunk, mlp_rows_func, padded_inputs, weight_table  # noqa: E402
from warp_etaik.kernels.timer import cycles, nanoseconds  # noqa: E402

DOF, WIDTH, DEPTH, M = 13, 256, 4, 16


def bench_kernel(fn, reps: int, with_grad: int, save_rows: int, WT):
    R, G, SR = int(reps), int(with_grad), int(save_rows)

    @wp.kernel(enable_backward=False, module="unique")
    def bench(x: wp.array2d(dtype=wp.float32), stride: int, n: int, wf0: wp.array2d(dtype=WT),
              wfh: wp.array2d(dtype=WT), wbh: wp.array2d(dtype=WT), w0: wp.array2d(dtype=WT),
              bias: wp.array2d(dtype=wp.float32), w_out: wp.array2d(dtype=wp.float32), b_out: float, n_res: int,
              save: wp.array2d(dtype=WT),
              # outputs
              y: wp.array(dtype=wp.float32), dx: wp.array2d(dtype=wp.float32),
              cyc: wp.array2d(dtype=wp.float64)):  # (blocks, 2) cycles and nanoseconds a call
        i, t = wp.tid()
        nt = wp.block_dim()
        block_barrier()
        c0 = cycles()
        n0 = nanoseconds()
        for _r in range(R):
            fn(x, i * stride, n, wf0, wfh, wbh, w0, bias, w_out, b_out, n_res, G, save, i * SR, t, nt, y, dx)
        block_barrier()
        c1 = cycles()
        n1 = nanoseconds()
        if t == 0:
            cyc[i, 0] = (c1 - c0) / wp.float64(R)
            cyc[i, 1] = (n1 - n0) / wp.float64(R)

    return bench


def reference(x, w0, wh, b, w_out, b_out):
    silu = lambda z: z / (1.0 + np.exp(-z))  # noqa: E731
    h = silu(x @ w0.T + b[0])
    for i, w in enumerate(wh):
        h = h + silu(h @ w.T + b[i + 1])
    return h @ w_out + b_out


def measure(device, rows: int, chunk: int, blocks: int, *, reps: int, block_dim: int, with_grad: int,
            seed: int = 0) -> dict:
    WT = wp.float16
    rng = np.random.default_rng(seed)
    n_in, W = 6 * DOF, WIDTH
    kin = padded_inputs(n_in)
    w0 = (rng.normal(size=(W, n_in)) / np.sqrt(n_in)).astype(np.float16).astype(np.float64)
    wh = [(rng.normal(size=(W, W)) / np.sqrt(W)).astype(np.float16).astype(np.float64) for _ in range(DEPTH - 1)]
    b = rng.normal(size=(DEPTH, W)) * 0.1
    w_out = rng.normal(size=W) / np.sqrt(W)
    b_out = 0.3
    stride = -(-rows // M) * M
    x = np.zeros((blocks * stride, kin))
    x[:, :n_in] = rng.uniform(-1.0, 1.0, size=(blocks * stride, n_in))
    wf0 = np.zeros((kin, W))
    wf0[:n_in] = w0.T
    w0p = np.zeros((W, kin))
    w0p[:, :n_in] = w0
    wt = lambda a: wp.array(np.ascontiguousarray(weight_table(a, n_in, W), dtype=np.float16), dtype=WT,  # noqa
                            device=device)
    f32 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.float32, device=device)  # noqa
    fn = mlp_rows_func(n_in, W, "silu", rows=M, chunk=chunk, dtype=WT)
    save_rows = DEPTH * M
    k = bench_kernel(fn, reps, with_grad, save_rows, WT)
    args = [f32(x), stride, rows, wt(wf0), wt(np.concatenate([w.T for w in wh])),
            wt(np.concatenate([w for w in reversed(wh)])), wt(w0p), f32(b), f32(w_out.reshape(1, W)), b_out,
            DEPTH - 1, wp.zeros((blocks * save_rows, W), dtype=WT, device=device)]
    y = wp.zeros(blocks * stride, dtype=wp.float32, device=device)
    dx = wp.zeros((blocks * stride, kin), dtype=wp.float32, device=device)
    cyc = wp.zeros((blocks, 2), dtype=wp.float64, device=device)
    for _ in range(3):  # the first launch loads the module
        wp.launch_tiled(k, dim=[blocks], inputs=args, outputs=[y, dx, cyc], block_dim=block_dim, device=device)
    wp.synchronize_device(device)
    ref = reference(x[:, :n_in], w0, wh, b, w_out, b_out)
    got = y.numpy()
    valid = np.concatenate([np.arange(i * stride, i * stride + rows) for i in range(blocks)])
    err = float(np.abs(got[valid] - ref[valid]).max() / max(np.abs(ref[valid]).max(), 1e-12))
    c = cyc.numpy()
    cyc_med, ns_med = float(np.median(c[:, 0])), float(np.median(c[:, 1]))
    nk = W // chunk
    flop = 2.0 * M * (kin * W + (DEPTH - 1) * W * W) * (2.0 if with_grad else 1.0) * -(-rows // M)
    return dict(rows=rows, chunk=chunk, blocks=blocks, block_dim=block_dim, with_grad=with_grad,
                chunks_a_call=kin // input_chunk(kin, chunk) + (DEPTH - 1) * nk * (2 if with_grad else 1)
                + (nk if with_grad else 0),
                cycles_per_call=cyc_med, us_per_call=ns_med / 1e3,
                flop_per_cycle=flop / cyc_med if cyc_med > 0 else None, rel_err=err)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--rows", type=int, nargs="+", default=[5, 16], help="rows a block evaluates a call")
    p.add_argument("--chunks", type=int, nargs="+", default=[128, 64], help="weight rows a chunk of the stream")
    p.add_argument("--blocks", type=int, nargs="+", default=[1, 132])
    p.add_argument("--block-dim", type=int, default=256)
    p.add_argument("--reps", type=int, default=20)
    p.add_argument("--value-only", action="store_true", help="also time value-only calls")
    p.add_argument("--out", help="directory for bench_mlp_block.json")
    a = p.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    dev = wp.get_device(a.device)
    print(f"device {dev.name} ({dev.alias}), warp {wp.config.version}")
    print("| rows | chunk | blocks | gradient | chunks a call | cycles a call | us a call | FLOP a cycle | "
          "rel. error |")
    print("|---|---|---|---|---|---|---|---|---|")
    out = []
    for grad in ([1, 0] if a.value_only else [1]):
        for rows in a.rows:
            for chunk in a.chunks:
                for blocks in a.blocks:
                    r = measure(dev, rows, chunk, blocks, reps=a.reps, block_dim=a.block_dim, with_grad=grad)
                    out.append(r)
                    fpc = f"{r['flop_per_cycle']:.0f}" if r["flop_per_cycle"] else "-"
                    print(f"| {rows} | {chunk} | {blocks} | {'yes' if grad else 'no'} | {r['chunks_a_call']} | "
                          f"{r['cycles_per_call']:.0f} | {r['us_per_call']:.1f} | {fpc} | {r['rel_err']:.1e} |",
                          flush=True)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        tmp = os.path.join(a.out, "bench_mlp_block.json.tmp")
        with open(tmp, "w") as f:
            json.dump(dict(device=dev.name, warp=wp.config.version, args=vars(a), rows=out), f, indent=1)
        os.replace(tmp, os.path.join(a.out, "bench_mlp_block.json"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
