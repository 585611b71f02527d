"""All GPU work of one session, run on the device machine (see ../shared/gpu/README.md).

    eval "$(bash .gpukit2/install-kit.sh)" && PYTHONPATH=$PWD:$PWD/.gpudeps:$PYTHONPATH \
        python tools/gpu_session.py --out $OUT --steps models solver

Steps:
    models   TOPPRA datasets (250,000 pairs per bundled system, every core) and the MLP time models
             trained on CUDA; checkpoints into $OUT/models and assets/models (for the later steps).
    solver   tools/bench_solver.py on CUDA (time per query, success, errors, TOPPRA time per objective).
Prints a short table last; full numbers go to JSON under --out.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time


def run(cmd: list[str], log, timeout=None) -> int:
    print("+", " ".join(cmd), flush=True)
    t = time.time()
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout)
        out, rc = p.stdout, p.returncode
    except subprocess.TimeoutExpired as e:
        out, rc = (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or ""), 124
    log.write(out)
    log.flush()
    lines = [ln for ln in out.splitlines() if "Module " not in ln]
    print("\n".join(lines[-60:]), flush=True)
    print(f"(exit {rc}, {time.time() - t:.1f} s)", flush=True)
    return rc


def step_models(a, log, py):
    os.makedirs(os.path.join(a.out, "models"), exist_ok=True)
    os.makedirs("assets/models", exist_ok=True)
    for name in a.systems:
        data = f"/tmp/data/{name}-toppra"
        run([py, "-m", "warp_etaik.cli", "dataset", "--system", name, "--pairs", str(a.pairs), "--labels", "toppra",
             "--out", data, "--no-progress"], log)
        ckpt = os.path.join(a.out, "models", f"{name}-toppra.pt")
        run([py, "-m", "warp_etaik.cli", "train", "--data", data, "--out", ckpt, "--device", a.torch_device,
             "--epochs", str(a.epochs), "--quiet"], log)
        if os.path.isfile(ckpt):
            shutil.copy(ckpt, os.path.join("assets", "models", f"{name}-toppra.pt"))
            shutil.copy(os.path.join(data, "meta.json"), os.path.join(a.out, "models", f"{name}-toppra-meta.json"))


def step_solver(a, log, py):
    args = ["--seeds", *map(str, a.seeds), "--problems", str(a.problems), "--systems", *a.systems,
            "--objectives", *a.objectives, "--repeats", str(a.repeats)]
    run([py, "tools/bench_solver.py", "--device", a.device, "--out", a.out, *args], log)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "gpu_out"))
    ap.add_argument("--device", default="cuda:0", help="Warp device")
    ap.add_argument("--torch-device", default="cuda", help="torch device for training")
    ap.add_argument("--steps", nargs="*", default=["solver"])
    ap.add_argument("--systems", nargs="*", default=["dual_franka", "ur5_iiwa"])
    ap.add_argument("--pairs", type=int, default=250_000)
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--seeds", nargs="*", type=int, default=[20, 2000, 200000])
    ap.add_argument("--problems", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--objectives", nargs="*", default=["distance", "closed_form", "mlp"])
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    os.environ.setdefault("WARP_CACHE_PATH", "/tmp/warpcache")
    py = sys.executable
    with open(os.path.join(a.out, f"gpu_session-{'-'.join(a.steps)}.log"), "w") as log:
        if shutil.which("nvidia-smi"):
            run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total", "--format=csv"], log)
        for s in a.steps:
            {"models": step_models, "solver": step_solver}[s](a, log, py)


if __name__ == "__main__":
    main()
