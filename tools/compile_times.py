"""Cold compile time of every Warp kernel module of the package (CI and first-use cost), one table.

    python tools/compile_times.py                 # CPU device, a fresh kernel cache
    python tools/compile_times.py --arch 90       # also an sm_90 (H100/H200) build, no GPU needed (NVRTC)

Each module is compiled into an empty cache directory (``--cache``, default a temporary one), so the numbers
are first-use costs. The CUDA build uses ``wp.compile_aot_module`` and also reports, per kernel, the registers a
thread and the stack frame (from ``cuobjdump -res-usage`` when it is installed, e.g. ``pip install
nvidia-cuda-cuobjdump``). Prints a table; ``--out DIR`` writes ``compile_times.json``.
"""

from __future__ import annotations

import argparse
import glob
import importlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

MODULES = ["cost", "cost_block", "time", "lbfgs", "select", "mppi", "fk", "pose", "time_mlp", "toppra", "trajopt"]


def _cuobjdump() -> str | None:
    exe = shutil.which("cuobjdump")
    if exe:
        return exe
    try:
        import nvidia

        for base in nvidia.__path__:
            hits = glob.glob(os.path.join(base, "cu*", "bin", "cuobjdump"))
            if hits:
                return hits[0]
    except ImportError:
        pass
    return None


def resource_usage(cubin: str) -> dict:
    """{kernel: {"registers": n, "stack_bytes": n}} of the forward kernels in a cubin (empty without cuobjdump)."""
    exe = _cuobjdump()
    if exe is None:
        return {}
    out = subprocess.run([exe, "-res-usage", cubin], capture_output=True, text=True).stdout
    usage, name = {}, None
    for line in out.splitlines():
        m = re.search(r"Function (\S+):", line)
        if m:
            name = m.group(1)
            continue
        m = re.search(r"REG:(\d+) STACK:(\d+)", line)
        if m and name and name.endswith("_cuda_kernel_forward"):
            short = re.sub(r"_[0-9a-f]{8}_cuda_kernel_forward$", "", name)
            while short in usage:  # overloads (float32, float64) of a generic kernel
                short += "'"
            usage[short] = dict(registers=int(m.group(1)), stack_bytes=int(m.group(2)))
    return usage


def _modules(wp, names):
    """(name, module) of each ``warp_etaik.kernels`` module, followed by the kernels it declares with
    ``module="unique"`` (their own Warp module each, e.g. for another block size), as ``name.kernel``."""
    for name in names:
        mod = importlib.import_module(f"warp_etaik.kernels.{name}")
        yield name, mod
        for attr, k in sorted(vars(mod).items()):
            if isinstance(k, wp.Kernel) and k.func.__module__ == mod.__name__ and k.module.name != mod.__name__:
                yield f"{name}.{attr}", k.module


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--modules", nargs="*", default=MODULES, help="modules of warp_etaik.kernels")
    p.add_argument("--arch", type=int, default=None, help="also build for this CUDA architecture (e.g. 90)")
    p.add_argument("--no-cpu", action="store_true", help="skip the CPU build")
    p.add_argument("--cache", default=None, help="kernel cache directory (default: a new temporary one)")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    import warp as wp

    cache = a.cache or tempfile.mkdtemp(prefix="warp_etaik_compile_")
    wp.config.kernel_cache_dir = cache
    wp.config.quiet = True
    wp.init()
    rows = []
    for name, mod in _modules(wp, a.modules):
        row = dict(module=name)
        if not a.no_cpu:
            t = time.perf_counter()
            wp.load_module(mod, device="cpu")
            row["cpu_s"] = time.perf_counter() - t
        if a.arch is not None:
            out_dir = os.path.join(cache, f"aot_sm{a.arch}", name)
            t = time.perf_counter()
            wp.compile_aot_module(mod, arch=a.arch, module_dir=out_dir, use_ptx=False)
            row[f"sm{a.arch}_s"] = time.perf_counter() - t
            cubins = glob.glob(os.path.join(out_dir, "*.cubin"))
            row["kernels"] = resource_usage(cubins[0]) if cubins else {}
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "kernels"}), flush=True)
    info = dict(warp=wp.__version__, python=sys.version.split()[0], cpus=os.cpu_count(),
                date=time.strftime("%Y-%m-%d %H:%M"), command="python tools/compile_times.py " + " ".join(
                    sys.argv[1:] if argv is None else argv))
    cols = [c for c in ("cpu_s", f"sm{a.arch}_s") if any(c in r for r in rows)]
    print(f"\nWarp {info['warp']}, {info['cpus']} CPUs, {info['date']}; cold builds (empty cache)\n")
    print("| module | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols))
    for r in rows:
        print(f"| {r['module']} | " + " | ".join(f"{r[c]:.1f}" for c in cols) + " |")
    print("| total | " + " | ".join(f"{sum(r[c] for r in rows):.1f}" for c in cols) + " |")
    if a.arch is not None and any(r.get("kernels") for r in rows):
        print(f"\nsm_{a.arch} registers / stack bytes a thread:\n")
        for r in rows:
            ks = ", ".join(f"{k} {v['registers']}/{v['stack_bytes']}" for k, v in sorted(r.get("kernels", {}).items()))
            if ks:
                print(f"- {r['module']}: {ks}")
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "compile_times.json"), "w") as f:
            json.dump(dict(info=info, rows=rows), f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
