"""tools/bench_kernels.py runs end to end at tiny sizes on the CPU device and writes every row (no timing checks)."""

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run_tool(script: str, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run ``tools/<script>`` with ``args`` from the repository root; fail the test with its output if it fails."""
    p = subprocess.run([sys.executable, os.path.join(ROOT, "tools", script), *args], capture_output=True, text=True,
                       cwd=ROOT, timeout=timeout)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p


def test_bench_kernels_cpu_tiny(tmp_path):
    p = _run_tool("bench_kernels.py", "--device", "cpu", "--sizes", "1", "20",
                  "--repeats", "2", "--warmup", "1", "--solve-repeats", "1", "--lbfgs-iters", "3", "--iters-lo", "1",
                  "--torch-threads", "1", "--cpu-graph", "--solve-configs", "short history:history=2",
                  "staged:fused=False", "--batch-problems", "2", "--batch-seeds", "4", "--out", str(tmp_path),
                  timeout=900)
    data = json.load(open(tmp_path / "bench_kernels.json"))
    assert data["info"]["versions"]["warp"] and data["ceilings"]["copy_bytes_per_s"] > 0
    rows = data["rows"]
    errors = [r for r in rows if "error" in r]
    assert not errors, errors
    done = {(r["item"], r["impl"], r["rows"], r["mode"]) for r in rows if "median_ms" in r}
    lm = "Solver.solve, objective=pose-only, LM polish only (16 iterations)"
    for size in (1, 20):
        for item, impl in [("fk", "warp_etaik fk_kernel"), ("fk", "newton.eval_fk (B worlds)"),
                           ("fk", "newton batched FK (newton.ik's)"),
                           ("jacobian", "warp_etaik fk + residual_jacobian"),
                           ("collision", "Solver._evaluate, collision weight only"),
                           ("cost", "Solver._evaluate, objective=distance"),
                           ("cost", "Solver._evaluate, objective=mlp"), ("mlp", "TimeTermMLP value + grad"),
                           ("solve", "Solver.solve, objective=mlp"), ("solve", "Solver.solve, objective=pose-only"),
                           ("solve", "newton.ik LM, 16 iterations"),
                           ("solve", lm), ("solve", f"{lm}, launches only"),
                           ("solve", "Solver.solve, objective=distance, short history"),
                           ("solve", "Solver.solve, objective=mlp, staged"),
                           ("iteration", "L-BFGS iteration, objective=distance")]:
            modes = {m for (i, n, s, m) in done if (i, n, s) == (item, impl, size)}
            assert modes, f"no row for {item} / {impl} at {size} rows"
        fk = [r for r in rows if r["item"] == "fk" and r["impl"] == "warp_etaik fk_kernel" and r["rows"] == size]
        assert {r["mode"] for r in fk} == {"eager", "graph (wp.ScopedCapture)"}
        assert all(r["bytes_per_row"] > 0 and r["flops_per_row"] > 0 and 0 < r["frac_bandwidth"] for r in fk)
    batch = [r for r in rows if r["item"] == "batch" and "median_ms" in r]
    assert {r["impl"] for r in batch} >= {"Solver.solve, objective=mlp, 2 problems",
                                          "Solver.solve, objective=mlp, 2 problems, staged"}
    assert all(r["problems"] == 2 and r["seeds"] == 4 and r["fused"] == ("staged" not in r["impl"]) for r in batch)
    mlp_solves = [r for r in rows if r["item"] == "solve" and "objective=mlp" in r["impl"] and "median_ms" in r]
    assert mlp_solves and all(r["mlp_precision"] == "fp32" for r in mlp_solves)  # the CPU's network is fp32
    mlp_its = [r for r in rows if r["item"] == "iteration" and r["impl"].endswith("objective=mlp")]
    assert mlp_its and all(r["mlp_precision"] == "fp32" for r in mlp_its)  # a FLOP fraction at that precision
    assert all(abs(r["frac_precision"] - r["frac_fp32"]) <= 1e-12 * abs(r["frac_fp32"]) for r in mlp_its)
    it = [r for r in rows if r["item"] == "iteration"]
    assert it and all(r["flops_per_row"] > 0 and r["bytes_per_row"] > 0 for r in it)
    newton = [r for r in rows if r["impl"].startswith("newton.eval_fk") and r["mode"] == "eager"]
    assert newton and all(r["tcp_check_m"] < 1e-4 for r in newton)  # same kinematics as ours
    lm_rows = [r for r in rows if r["impl"].startswith(lm) and "median_ms" in r]
    assert lm_rows and all(r["lbfgs_iters"] == 0 and r["mppi_iters"] == 0 for r in lm_rows)
    ik = [r for r in rows if r["impl"].startswith("newton.ik") and r["mode"] == "eager"]
    assert ik and max(r["success"] for r in ik) > 0.0  # the peer row really solves (success from our own FK)
    # pytorch_kinematics: measured when importable, otherwise a clean skip row
    pk = [r for r in rows if r["impl"].startswith("pytorch_kinematics")]
    assert pk and all("median_ms" in r or "skipped" in r for r in pk)
    assert "| item | implementation |" in p.stdout  # the Markdown table is printed last


def test_profile_solve_cpu_tiny(tmp_path):
    """tools/profile_solve.py lists every kernel of a solve with its launch count (CPU: timed wp.launch calls)."""
    _run_tool("profile_solve.py", "--device", "cpu", "--seeds", "4", "--path", "staged",
              "--objectives", "distance", "--out", str(tmp_path), timeout=900)
    (res,) = json.load(open(tmp_path / "profile.json"))["results"]
    n = {k["name"]: k["n"] for k in res["per_kernel"]}
    # 100 L-BFGS iterations: the first direction, then one acceptance-and-next-direction launch each
    assert n["lbfgs_step_kernel"] == 101
    assert n["fk_kernel"] >= 101 and n["spread_kernel"] == n["fk_kernel"] and n["polish_kernel"] == 1
    assert res["busy_ms"] > 0 and res["wall_ms"] > 0


def test_compare_solvers_cpu_tiny(tmp_path):
    """tools/compare_solvers.py: every configuration solves the same problems, TOPPRA times written per problem."""
    p = _run_tool("compare_solvers.py", "--device", "cpu", "--seeds", "8", "--problems", "2", "--configs",
                  "fp32:time_line_search='exact'", "bf16:time_line_search='exact',precision='bf16'",
                  "short:lbfgs_iters=6,num_seeds=4", "--out", str(tmp_path))
    rows = json.load(open(tmp_path / "compare_solvers.json"))["rows"]
    assert set(rows) == {"fp32", "bf16", "short"}
    assert rows["bf16"]["config"] == {"time_line_search": "exact", "precision": "bf16"}
    for r in rows.values():
        assert len(r["toppra"]) == 2 and all(0.0 < t < 30.0 for t in r["toppra"])
        assert all(abs(m - t) < 0.5 * t for m, t in zip(r["time_term"], r["toppra"], strict=True))  # a fit model
    assert rows["short"]["config"] == {"lbfgs_iters": 6, "num_seeds": 4}
    assert "bf16 against fp32" in p.stdout and "short against fp32" in p.stdout


def test_bench_mlp_tile_cpu_tiny(tmp_path):
    """tools/bench_mlp_tile.py on the CPU device: the tile kernel's row beside torch's, both close to float64."""
    _run_tool("bench_mlp_tile.py", "--device", "cpu", "--rows", "37",
              "--trials", "3", "--out", str(tmp_path))
    rows = json.load(open(tmp_path / "bench_mlp_tile.json"))["rows"]
    assert {r["method"].split()[0] for r in rows} == {"torch", "tile"}
    for r in rows:
        assert r["rows"] == 37 and r["us"] > 0
        assert r["max_abs_err64_y"] < 1e-5 * max(1.0, r["scale_y"]) and r["max_abs_err64_dx"] < 1e-5


def test_compile_times_cpu_tiny(tmp_path):
    """tools/compile_times.py: two small modules built from an empty cache, timed, written to JSON."""
    p = _run_tool("compile_times.py", "--modules", "fk", "mppi",
                  "--cache", str(tmp_path / "cache"), "--out", str(tmp_path))
    rows = json.load(open(tmp_path / "compile_times.json"))["rows"]
    assert [r["module"] for r in rows] == ["fk", "mppi"] and all(r["cpu_s"] > 0 for r in rows)
    assert "| total |" in p.stdout


def test_bench_tile_matmul_cpu_tiny(tmp_path):
    """tools/bench_tile_matmul.py: the dense and the padded layouts multiply the same matrices (checked against a
    float64 product), with a padding that is not a multiple of the width."""
    _run_tool("bench_tile_matmul.py", "--device", "cpu", "--rows", "16", "--k", "32", "--n", "48", "--pads", "0", "5",
              "--reps", "2", "--blocks", "1", "--out", str(tmp_path))
    rows = json.load(open(tmp_path / "bench_tile_matmul.json"))["rows"]
    assert [(r["rows"], r["k"], r["n"], r["pad"]) for r in rows] == [(16, 32, 48, 0), (16, 32, 48, 5)]
    assert all(r["rel_err"] < 1e-3 for r in rows), rows


def test_bench_block_rows_cpu_tiny(tmp_path):
    """tools/bench_block_rows.py: the fused solve with its rows and histories in shared memory, with the rows only
    and on global memory, on the same problems: the three kernels (their shared tiles as built) give the same
    answers bit for bit on the CPU."""
    p = _run_tool("bench_block_rows.py", "--device", "cpu", "--objectives", "closed_form", "--seeds", "4",
                  "--repeats", "1", "--out", str(tmp_path), timeout=900)
    rows = json.load(open(tmp_path / "bench_block_rows.json"))["rows"]
    assert [r["variant"] for r in rows] == ["full", "rows", "global"]
    full, part, glob = rows
    assert full["local"][3] > 0 and part["local"][3] == 0 and part["local"][0] == full["local"][0] > 0
    assert glob["local"] is None
    assert full["answers"] == part["answers"] == glob["answers"] and len(full["answers"]) == 3
    assert "| closed_form | 4 |" in p.stdout and "| True |" in p.stdout
