"""All GPU work of one session, run on the device machine (see ../shared/gpu/README.md).

    eval "$(bash .gpukit2/install-kit.sh)" && PYTHONPATH=$PWD:$PWD/.gpudeps:$PYTHONPATH \
        python tools/gpu_session.py --out $OUT --steps models solver

Steps (each given a share of --budget seconds; a step cut short keeps what it wrote):
    models     TOPPRA datasets (250,000 pairs per bundled system, every core) and the MLP time models
               trained on CUDA; checkpoints into $OUT/models and assets/models (for the later steps).
    solver     tools/bench_solver.py on CUDA (time per query, success, errors, TOPPRA time per objective).
    kernels    tools/bench_kernels.py on CUDA (kernel microbenchmarks, peers, floor fractions); with
               --baseline DIR also from an older tree, same arguments, into --out/baseline.
    profile    tools/profile_solve.py on CUDA (GPU time per kernel of one solve, launch gaps); with --baseline DIR
               also from the older tree, into --out/profile_baseline.
    tests      the CUDA-only tests (tests/test_cuda.py; skipped on the CPU).
    collision  tools/collision_session.py (planner bench, trajopt labels, collision-aware model).
    evaluate   warp-etaik evaluate, once per --eval entry ("EXPERIMENT[@NAME] [flags]"), into
               --out/eval_NAME (NAME defaults to EXPERIMENT); add --resume to an entry to continue
               the run that an earlier call in the same folder left unfinished.
With --pack FILE.tgz the whole --out folder comes back as one file.
Prints a short table last; full numbers go to JSON under --out.
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import time


def run(cmd: list[str], log, timeout=None, cwd=None, env=None) -> int:
    print("+", " ".join(cmd), flush=True)
    t = time.time()
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout,
                           cwd=cwd, env=env)
        out, rc = p.stdout, p.returncode
    except subprocess.TimeoutExpired as e:
        out, rc = (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or ""), 124
    log.write(out)
    log.flush()
    lines = [ln for ln in out.splitlines() if "Module " not in ln]
    print("\n".join(lines[-60:]), flush=True)
    print(f"(exit {rc}, {time.time() - t:.1f} s)", flush=True)
    return rc


def step_models(a, log, py, budget):
    """TOPPRA data sets and residual time models (``--base closed_form``) for each bundled system."""
    os.makedirs(os.path.join(a.out, "models"), exist_ok=True)
    os.makedirs("assets/models", exist_ok=True)
    names = a.model_systems or a.systems
    share = budget / max(1, len(names))
    for name in names:
        t0 = time.time()
        data = f"/tmp/data/{name}-toppra"
        run([py, "-m", "warp_etaik.cli", "dataset", "--system", name, "--pairs", str(a.pairs), "--labels", "toppra",
             "--out", data, "--no-progress"], log, timeout=0.6 * share)
        ckpt = os.path.join(a.out, "models", f"{name}-toppra.pt")
        left = max(30.0, share - (time.time() - t0))
        run([py, "-m", "warp_etaik.cli", "train", "--data", data, "--out", ckpt, "--device", a.torch_device,
             "--epochs", str(a.epochs), "--batch-size", str(a.batch_size), "--base", "closed_form", "--quiet"],
            log, timeout=left)
        if os.path.isfile(ckpt):
            shutil.copy(ckpt, os.path.join("assets", "models", f"{name}-toppra.pt"))
            os.makedirs("/tmp/models_new", exist_ok=True)  # a later warm call copies them back into assets/
            shutil.copy(ckpt, os.path.join("/tmp/models_new", f"{name}-toppra.pt"))
            shutil.copy(os.path.join(data, "meta.json"), os.path.join(a.out, "models", f"{name}-toppra-meta.json"))


def step_solver(a, log, py, budget):
    args = ["--seeds", *map(str, a.seeds), "--problems", str(a.problems), "--systems", *a.systems,
            "--objectives", *a.objectives, "--repeats", str(a.repeats), "--time-budget", str(budget - 30)]
    run([py, "tools/bench_solver.py", "--device", a.device, "--out", a.out, *args], log, timeout=budget)


def step_kernels(a, log, py, budget):
    """tools/bench_kernels.py; with --baseline DIR also from that tree (same card, same call; --baseline-args)."""
    share = budget / 2 if a.baseline else budget
    run([py, "tools/bench_kernels.py", "--device", a.device, "--out", a.out, "--time-budget", str(share - 30),
         *shlex.split(a.kernel_args)], log, timeout=share)
    if a.baseline:
        base = os.path.abspath(a.baseline)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([base, os.environ.get("PYTHONPATH", "")]))
        run([py, os.path.join(base, "tools", "bench_kernels.py"), "--device", a.device,
             "--out", os.path.join(os.path.abspath(a.out), "baseline"), "--time-budget", str(share - 30),
             *shlex.split(a.kernel_args if a.baseline_args is None else a.baseline_args)], log, timeout=share, cwd=base,
            env=env)


def step_tests(a, log, py, budget):
    """The CUDA-only tests (skipped on the CPU), e.g. the time term on a second stream inside a graph."""
    run([py, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "tests/test_cuda.py"], log, timeout=budget)


def step_profile(a, log, py, budget):
    """tools/profile_solve.py; with --baseline DIR also from that tree (into --out/profile_baseline)."""
    share = budget / 2 if a.baseline else budget
    run([py, "tools/profile_solve.py", "--device", a.device, "--out", os.path.join(a.out, "profile"),
         *shlex.split(a.profile_args)], log, timeout=share)
    if a.baseline:
        base = os.path.abspath(a.baseline)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([base, os.environ.get("PYTHONPATH", "")]))
        run([py, os.path.join(base, "tools", "profile_solve.py"), "--device", a.device,
             "--out", os.path.join(os.path.abspath(a.out), "profile_baseline"), *shlex.split(a.profile_args)], log,
            timeout=share, cwd=base, env=env)


def step_collision(a, log, py, budget):
    run([py, "tools/collision_session.py", "--device", a.device, "--out", os.path.join(a.out, "collision"),
         "--data", "/tmp/data/ur5_iiwa-trajopt", "--local-fraction", "0.3", "--time-budget", str(budget - 150),
         "--instances", str(a.collision_instances), "--steps", *a.collision_steps], log, timeout=budget)


def step_evaluate(a, log, py, budget):
    """``warp-etaik evaluate`` per ``--eval`` entry ("EXPERIMENT [flags]"), sharing the budget in order.

    Every run writes its table and JSON after each row, so a run cut short keeps its finished rows.
    """
    t_end = time.time() + budget
    for k, spec in enumerate(a.eval):
        exp, *flags = shlex.split(spec)
        exp, _, name = exp.partition("@")
        name = name or exp
        left = t_end - time.time()
        share = a.eval_budget[k] if k < len(a.eval_budget) else left / (len(a.eval) - k)
        share = min(share, left)
        if share < 30:
            print(f"evaluate {name}: skipped, {left:.0f} s left", flush=True)
            continue
        out = os.path.join(a.out, f"eval_{name}")
        run([py, "-m", "warp_etaik.cli", "evaluate", "--experiment", exp, "--device", a.device, "--out", out,
             "--quiet", *flags], log, timeout=share)


def pack(a, part_bytes: int = 15 << 20) -> None:
    """Everything under --out as one tar.gz (the device tool brings back at most 8 files, 16 MiB each);
    a larger archive is split into FILE.tgz.part00, .part01, ... (join them with ``cat``)."""
    import tarfile

    os.makedirs(os.path.dirname(os.path.abspath(a.pack)), exist_ok=True)
    tmp = a.pack + ".tmp"
    with tarfile.open(tmp, "w:gz") as tar:
        tar.add(a.out, arcname=os.path.basename(os.path.normpath(a.out)))
    size = os.path.getsize(tmp)
    if size <= part_bytes:
        os.replace(tmp, a.pack)
    else:
        with open(tmp, "rb") as f:
            for k, chunk in enumerate(iter(lambda: f.read(part_bytes), b"")):
                with open(f"{a.pack}.part{k:02d}", "wb") as g:
                    g.write(chunk)
        os.remove(tmp)
    print(f"packed {a.out} -> {a.pack}{'' if size <= part_bytes else '.partNN'} ({size / 1e6:.1f} MB)", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "gpu_out"))
    ap.add_argument("--device", default="cuda:0", help="Warp device")
    ap.add_argument("--torch-device", default="cuda", help="torch device for training")
    ap.add_argument("--steps", nargs="*", default=["solver"])
    ap.add_argument("--budget", nargs="*", type=float, default=[], help="seconds per step (default 540 each)")
    ap.add_argument("--systems", nargs="*", default=["dual_franka", "ur5_iiwa"])
    ap.add_argument("--pairs", type=int, default=250_000)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--batch-size", type=int, default=2048)
    ap.add_argument("--collision-instances", type=int, default=500)
    ap.add_argument("--collision-steps", nargs="*", default=["bench", "dataset", "train", "eval"],
                    help="stages of tools/collision_session.py in the collision step")
    ap.add_argument("--model-systems", nargs="*", default=None, help="systems of the models step (default --systems)")
    ap.add_argument("--kernel-args", default="", help="extra arguments of tools/bench_kernels.py, one string")
    ap.add_argument("--baseline", default=None,
                    help="kernels and profile steps: also run them from this tree (an older commit; same card)")
    ap.add_argument("--baseline-args", default=None,
                    help="arguments of the baseline's bench_kernels.py (default: --kernel-args; an older tree may "
                         "lack newer options)")
    ap.add_argument("--profile-args", default="", help="extra arguments of tools/profile_solve.py, one string")
    ap.add_argument("--seeds", nargs="*", type=int, default=[20, 2000, 200000])
    ap.add_argument("--problems", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--objectives", nargs="*", default=["distance", "closed_form", "mlp"])
    ap.add_argument("--eval", nargs="*", default=["ablation", "collision", "general"],
                    help='evaluate step: one "EXPERIMENT[@NAME] [flags of warp-etaik evaluate]" string per run')
    ap.add_argument("--eval-budget", nargs="*", type=float, default=[],
                    help="seconds for each --eval entry (default: an equal share of what is left)")
    ap.add_argument("--pack", default=None, help="finally pack --out into this tar.gz (e.g. $OUT/call2.tgz)")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    os.environ.setdefault("WARP_CACHE_PATH", "/tmp/warpcache")
    os.environ.setdefault("PYTHONWARNINGS", "ignore::SyntaxWarning")  # toppra's docstrings on Python 3.12
    py = sys.executable
    with open(os.path.join(a.out, f"gpu_session-{'-'.join(a.steps)}.log"), "w") as log:
        if shutil.which("nvidia-smi"):
            run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total", "--format=csv"], log)
        steps = {"models": step_models, "solver": step_solver, "kernels": step_kernels, "profile": step_profile,
                 "tests": step_tests,
                 "collision": step_collision, "evaluate": step_evaluate}
        try:
            for i, s in enumerate(a.steps):
                budget = a.budget[i] if i < len(a.budget) else 540.0
                steps[s](a, log, py, budget)
        finally:
            log.flush()
            if a.pack:
                pack(a)


if __name__ == "__main__":
    main()
