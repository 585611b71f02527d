"""All GPU work of one session, run on the device machine (see ../shared/gpu/README.md).

    eval "$(bash .gpukit2/install-kit.sh)" && python tools/gpu_session.py --out $OUT [--quick]

Runs the solver benchmark (tools/bench_solver.py) on CUDA and prints its table; writes JSON under --out.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time


def run(cmd: list[str], log) -> int:
    print("+", " ".join(cmd), flush=True)
    t = time.time()
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log.write(p.stdout)
    print(p.stdout[-6000:], flush=True)
    print(f"(exit {p.returncode}, {time.time() - t:.1f} s)", flush=True)
    return p.returncode


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "gpu_out"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--steps", nargs="*", default=["solver"])
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    os.environ.setdefault("WARP_CACHE_PATH", "/tmp/warpcache")
    py = sys.executable
    with open(os.path.join(a.out, "gpu_session.log"), "w") as log:
        run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total", "--format=csv"], log)
        if "solver" in a.steps:
            if a.quick:
                args = ["--seeds", "20", "2000", "--problems", "200", "--objectives", "distance", "closed_form",
                        "--repeats", "5"]
            else:
                args = ["--seeds", "20", "2000", "200000", "--problems", "1000"]
            run([py, "tools/bench_solver.py", "--device", "cuda:0", "--out", a.out, *args], log)


if __name__ == "__main__":
    main()
