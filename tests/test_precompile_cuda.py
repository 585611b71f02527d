"""tools/precompile_cuda.py: a CPU run leaves sm_90 cubins where Warp's CUDA loader looks for them.

The oracle for the file names is Warp's own ahead-of-time API (``wp.compile_aot_module``), for the block size
it builds; a tiled launch must get its own variant at the block size it has on CUDA (the CPU runs it with one
thread a block). Skipped where Warp's NVRTC cannot build sm_90.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest
import warp as wp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOOL = os.path.join(ROOT, "tools", "precompile_cuda.py")

wp.init()
pytestmark = pytest.mark.skipif(90 not in getattr(wp._src.context.runtime, "nvrtc_supported_archs", set()),
                                reason="Warp's NVRTC cannot build sm_90 here")

KERNELS = textwrap.dedent('''
    import warp as wp

    @wp.kernel
    def scale_kernel(x: wp.array(dtype=wp.float32), s: float, y: wp.array(dtype=wp.float32)):
        i = wp.tid()
        y[i] = s * x[i]

    @wp.kernel(module="unique")
    def block_sum_kernel(x: wp.array2d(dtype=wp.float32), y: wp.array(dtype=wp.float32)):
        i, lane = wp.tid()
        t = wp.tile_load(x[i], shape=32)
        s = wp.tile_sum(t)
        if lane == 0:
            y[i] = s[0]
''')

SCRIPT = textwrap.dedent('''
    import sys

    import numpy as np
    import warp as wp
    import precompile_kernels as k

    x = wp.array(np.arange(64, dtype=np.float32).reshape(2, 32), device="cpu")
    y = wp.zeros(2, dtype=wp.float32, device="cpu")
    wp.launch_tiled(k.block_sum_kernel, dim=[2], inputs=[x], outputs=[y], block_dim=32, device="cpu")
    assert np.allclose(y.numpy(), [496.0, 1520.0])
    z = wp.zeros(64, dtype=wp.float32, device="cpu")
    wp.launch(k.scale_kernel, dim=64, inputs=[x.flatten(), 2.0], outputs=[z], device="cpu")
    assert z.numpy()[5] == 10.0
    sys.exit(0)
''')


def _run(tmp_path, *args):
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cpu_cache"), PYTHONPATH=str(tmp_path))
    return subprocess.run([sys.executable, TOOL, "--cache", str(tmp_path / "cuda"), *args, "--",
                           str(tmp_path / "script.py")], capture_output=True, text=True, env=env, timeout=600)


def test_precompile_cuda_cache_layout(tmp_path):
    (tmp_path / "precompile_kernels.py").write_text(KERNELS)
    (tmp_path / "script.py").write_text(SCRIPT)
    p = _run(tmp_path, "--pack", str(tmp_path / "cache.tar.xz"))
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    root = tmp_path / "cuda" / wp.config.version
    meta = json.load(open(root / "precompile.json"))
    mods = {(m["module"], m["block_dim"]): m for m in meta["modules"]}
    assert sorted(bd for _, bd in mods) == [32, 256] and ("precompile_kernels", 256) in mods
    (tiled_name, _), tiled = next((key, m) for key, m in mods.items() if key[1] == 32)
    assert tiled_name.startswith("block_sum_kernel")
    assert all(m["status"] == "compiled" for m in mods.values())
    for m in mods.values():  # the cubin (an ELF for EM_CUDA = 190) and the meta, nothing else
        files = sorted(os.listdir(root / m["id"]))
        assert files == sorted([f"{m['id']}.meta", f"{m['id']}.sm90.cubin"]), files
        elf = (root / m["id"] / f"{m['id']}.sm90.cubin").read_bytes()
        assert elf[:4] == b"\x7fELF" and int.from_bytes(elf[18:20], "little") == 190

    # Warp's AOT compile of the plain module (block_dim 256) names the same directory and files
    sys.path.insert(0, str(tmp_path))
    try:
        import precompile_kernels as k
    finally:
        sys.path.remove(str(tmp_path))
    aot = tmp_path / "aot"
    wp.compile_aot_module(k.scale_kernel.module, arch=90, module_dir=str(aot), use_ptx=False)
    plain = mods[("precompile_kernels", 256)]
    assert sorted(f for f in os.listdir(aot) if f.endswith((".cubin", ".meta"))) == \
        sorted([f"{plain['id']}.meta", f"{plain['id']}.sm90.cubin"])
    # the tiled kernel's variant is the one for 32 threads a block, not the CPU's one
    assert tiled["id"] == k.block_sum_kernel.module.get_module_identifier(block_dim=32)
    assert tiled["id"] != k.block_sum_kernel.module.get_module_identifier(block_dim=1)

    # a second process finds every module (the hashes are stable), and the tarball holds them
    p = _run(tmp_path, "--check")
    assert p.returncode == 0 and p.stderr.count("present") == 2, p.stdout[-2000:] + p.stderr[-2000:]
    import tarfile

    with tarfile.open(tmp_path / "cache.tar.xz") as tar:
        names = tar.getnames()
    assert f"{wp.config.version}/{plain['id']}/{plain['id']}.sm90.cubin" in names



FUSED = textwrap.dedent('''
    from warp_etaik import Solver, load_system

    s = load_system("ur5_iiwa")
    Solver(s, objective="closed_form", num_seeds=4, fused=True, device="cpu")
    Solver(s, objective="mlp", time_model="ur5_iiwa-toppra", num_seeds=4, fused=True, device="cpu")
''')


IDENTIFIERS = textwrap.dedent('''
    import json

    import warp as wp

    from warp_etaik import Solver, load_system
    from warp_etaik._src.ik import fused
    from warp_etaik.kernels import solve as ksolve

    wp.config.quiet = True
    system = load_system("ur5_iiwa")
    plain = ksolve.solve_kernel(dof=13, lanes=fused.step_lanes(13, cuda=True))[0].module  # CUDA's: no shared rows
    cpu = Solver(system, objective="mlp", time_model="ur5_iiwa-toppra", num_seeds=4, fused=True,
                 device="cpu")
    (kernel, bd), = cpu._fused.cuda_kernels()
    print(json.dumps(dict(plain=plain.get_module_identifier(block_dim=fused.BLOCK_PLAIN),
                          mlp_cpu=cpu._fused.kernel.module.name,
                          mlp_cuda=kernel.module.get_module_identifier(block_dim=bd), mlp_block=bd)))
''')


def test_precompile_names_the_fused_kernels_cuda_variants(tmp_path):
    """Building a fused solver on the CPU names the kernel it launches on CUDA: the closed form's at 256 threads a
    block and the network's half-precision variant (another module than the CPU's float32 one) at 256, not the
    CPU's one-thread blocks (``--check``: nothing is compiled). The expected names come from a fresh process, as
    on a GPU machine."""
    from warp_etaik._src.ik import fused

    (tmp_path / "script.py").write_text(FUSED)
    p = _run(tmp_path, "--check")
    lines = [line for line in p.stderr.splitlines() if line.startswith("[precompile]")]
    found = {(line.split()[2], int(line.split("block_dim=")[1].split()[0])) for line in lines}
    (tmp_path / "ids.py").write_text(IDENTIFIERS)
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cpu_cache"))
    q = subprocess.run([sys.executable, str(tmp_path / "ids.py")], capture_output=True, text=True, env=env,
                       timeout=600)
    assert q.returncode == 0, q.stderr[-2000:]
    ids = json.loads(q.stdout.strip().splitlines()[-1])
    assert (ids["plain"], fused.BLOCK_PLAIN) in found, lines
    mlp = [ident for ident, bd in found if "_mlp_" in ident]
    assert len(mlp) == 1 and "float16" in mlp[0] and (mlp[0], fused.BLOCK_MLP) in found, lines
    assert "float32" in ids["mlp_cpu"] and ids["mlp_cpu"] not in mlp[0]
    assert ids["mlp_block"] == 256 and ids["mlp_cuda"] == mlp[0]


FUSED_SOLVE = textwrap.dedent('''
    from warp_etaik import Solver, load_system

    s = load_system("ur5_iiwa")
    solver = Solver(s, objective="closed_form", num_seeds=2, mppi_iters=0, lbfgs_iters=1, refine_iters=0,
                    fused=True, device="cpu")
    solver.solve(s.relative_pose(s.sample_configurations(1, seed=1)), s.sample_configurations(1, seed=2))
''')


def test_precompile_skips_the_fused_kernels_cpu_build(tmp_path):
    """A fused solve on the CPU launches its kernel with one thread a block: that build is not named for sm_90 (CUDA
    launches the 256-thread one), while the staged kernels the solve also launches (its start check) are."""
    from warp_etaik._src.ik import fused

    (tmp_path / "script.py").write_text(FUSED_SOLVE)
    p = _run(tmp_path, "--check")
    lines = [line for line in p.stderr.splitlines() if line.startswith("[precompile]")]
    solve = [line for line in lines if " wp_solve_d13_" in line]
    assert solve and all(f"block_dim={fused.BLOCK_PLAIN}" in line for line in solve), lines
    assert any("kernels.cost" in line for line in lines), lines
