"""Microbenchmark: one block's ``wp.tile_matmul`` from shared memory, with dense or padded rows.

    python tools/bench_tile_matmul.py --device cuda:0 --rows 16 32 --pads 0 8 --out DIR
    python tools/bench_tile_matmul.py --device cpu --rows 16          # correctness only (the clocks read 0)

The product is the fused solve's network layer (``kernels/mlp_block.py``): ``out (M, N) += a (M, K) @ b (K, N)``
with ``a`` and ``b`` in shared memory (``--dtype fp16``: half inputs, float32 accumulation; ``fp32``: float32 or,
with ``--tf32``, TF32 inputs) and ``out`` a float32 shared tile. A row of padding ``P`` (``--pads``) allocates every
tile ``P`` elements wider and multiplies views of the first columns, the layout ``kernels/mlp_block.py`` uses
(``SMEM_PAD``). Each of ``--blocks`` blocks (``--block-dim`` threads) repeats the product ``--reps`` times between
two reads of the SM's cycle counter (after a block barrier); the table shows the median cycles a product over the
blocks, FLOP a cycle (``2 M K N`` / cycles) and the result's largest error relative to a float64 product of the
same (rounded) inputs. Prints the device and versions; ``--out DIR`` writes ``bench_tile_matmul.json`` there.
"""

import argparse
import json
import os

import numpy as np
import warp as wp

from warp_etaik.kernels.lbfgs import block_barrier
from warp_etaik.kernels.timer import cycles


def product_kernel(M: int, K: int, N: int, pad: int, dtype, tf32: bool, reps: int):
    """A kernel ``(a_g, b_g) -> (out_g, cycles)`` timing ``reps`` products of padded shared tiles in each block."""
    KP, NP = K + pad, N + pad
    DT = dtype
    TF32 = bool(tf32)

    @wp.kernel(enable_backward=False, module="unique")
    def product(a_g: wp.array2d(dtype=DT),  # (M, K + pad)
                b_g: wp.array2d(dtype=DT),  # (K, N + pad)
                # outputs
                out_g: wp.array2d(dtype=wp.float32),  # (M, N) the sum of the reps products
                cyc: wp.array(dtype=wp.float64)):  # (blocks,) cycles a product
        i, t = wp.tid()
        a_full = wp.tile_load(a_g, shape=(M, KP), offset=(0, 0), storage="shared")
        b_full = wp.tile_load(b_g, shape=(K, NP), offset=(0, 0), storage="shared")
        z_full = wp.tile_zeros(shape=(M, NP), dtype=wp.float32, storage="shared")
        a = wp.tile_view(a_full, offset=(0, 0), shape=(M, K))
        b = wp.tile_view(b_full, offset=(0, 0), shape=(K, N))
        z = wp.tile_view(z_full, offset=(0, 0), shape=(M, N))
        block_barrier()
        t0 = cycles()
        for _r in range(reps):
            if wp.static(TF32):
                wp.tile_matmul(a, b, z, precision="tf32")
            else:
                wp.tile_matmul(a, b, z)
        block_barrier()
        t1 = cycles()
        wp.tile_store(out_g, z)
        if t == 0:
            cyc[i] = (t1 - t0) / wp.float64(reps)

    return product


def measure(device, M: int, K: int, N: int, pad: int, *, dtype: str, tf32: bool, reps: int, blocks: int,
            block_dim: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    np_dt, wp_dt = (np.float16, wp.float16) if dtype == "fp16" else (np.float32, wp.float32)
    a = rng.normal(size=(M, K)).astype(np_dt)
    b = (rng.normal(size=(K, N)) / np.sqrt(K)).astype(np_dt)
    ref = a.astype(np.float64) @ b.astype(np.float64) * reps
    k = product_kernel(M, K, N, pad, wp_dt, tf32, reps)
    ag = wp.array(np.pad(a, ((0, 0), (0, pad))), dtype=wp_dt, device=device)
    bg = wp.array(np.pad(b, ((0, 0), (0, pad))), dtype=wp_dt, device=device)
    out = wp.zeros((M, N), dtype=wp.float32, device=device)
    cyc = wp.zeros(blocks, dtype=wp.float64, device=device)
    bd = block_dim  # (the CPU runs a block as one thread whatever it is)
    for _ in range(3):  # the first launch loads the module
        out.zero_()
        wp.launch_tiled(k, dim=[blocks], inputs=[ag, bg], outputs=[out, cyc], block_dim=bd, device=device)
    wp.synchronize_device(device)
    err = float(np.abs(out.numpy() - ref).max() / np.abs(ref).max())
    c = float(np.median(cyc.numpy()))
    return dict(rows=M, k=K, n=N, pad=pad, dtype=dtype, tf32=tf32, cycles_per_product=c,
                flop_per_cycle=2.0 * M * K * N / c if c > 0 else None, rel_err=err)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--rows", type=int, nargs="+", default=[16, 32], help="M of the products")
    p.add_argument("--k", type=int, default=256)
    p.add_argument("--n", type=int, default=256)
    p.add_argument("--pads", type=int, nargs="+", default=[0, 8], help="elements of padding a shared row")
    p.add_argument("--dtype", choices=["fp16", "fp32"], default="fp16")
    p.add_argument("--tf32", action="store_true", help="TF32 inputs (fp32 only)")
    p.add_argument("--reps", type=int, default=20)
    p.add_argument("--blocks", type=int, default=4)
    p.add_argument("--block-dim", type=int, default=256)
    p.add_argument("--out", help="directory for bench_tile_matmul.json")
    args = p.parse_args(argv)
    if args.tf32 and args.dtype != "fp32":
        p.error("--tf32 needs --dtype fp32")
    wp.init()
    dev = wp.get_device(args.device)
    print(f"device {dev.name} ({dev.alias}), warp {wp.config.version}")
    rows = []
    print("| M | K | N | pad | dtype | cycles a product | FLOP a cycle | rel. error |")
    print("|---|---|---|---|---|---|---|---|")
    for m in args.rows:
        for pad in args.pads:
            r = measure(dev, m, args.k, args.n, pad, dtype=args.dtype, tf32=args.tf32, reps=args.reps,
                        blocks=args.blocks, block_dim=args.block_dim)
            rows.append(r)
            fpc = f"{r['flop_per_cycle']:.0f}" if r["flop_per_cycle"] else "-"
            dt = args.dtype + ("/tf32" if args.tf32 else "")
            print(f"| {m} | {args.k} | {args.n} | {pad} | {dt} | {r['cycles_per_product']:.0f} | {fpc} | "
                  f"{r['rel_err']:.1e} |", flush=True)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "bench_tile_matmul.json"), "w") as f:
            json.dump(dict(device=dev.name, warp=wp.config.version, args=vars(args), rows=rows), f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
