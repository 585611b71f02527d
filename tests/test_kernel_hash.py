"""The fused kernels' module hashes (the names of their kernel-cache entries) do not depend on what the process
built before.

Warp names a module's cached binaries by a hash of its functions. Where building a function changes what the hash
reads (a ``wp.static`` expression of a loop variable resolved only then, a tile parameter annotated with register
storage specialised to the shared tile it is called with), a kernel hashed before any module of the process was
compiled gets another name than the same kernel hashed after: a compile cache made by one script then misses in
another (a fused network kernel is two minutes of NVRTC on a GPU machine). Checked in a fresh process (another
test's builds would resolve the functions first) for both systems' fused kernels, their CUDA variants and the CPU
build: every function's hash before and after Warp's code generation (``ModuleBuilder``, no compiler) is the same.
"""

import json
import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = textwrap.dedent('''
    import json
    import warp as wp
    wp.config.quiet = True
    from warp._src.context import ModuleBuilder, ModuleHasher
    from warp_etaik import Solver, load_system

    def function_hashes(module, block_dim):
        options = module.resolve_options(wp.config, block_dim=block_dim)
        hasher = ModuleHasher(module._get_live_kernels(), options)
        return {f.key: h.hex() for f, h in hasher.function_hashes.items()}, hasher.get_hash().hex()

    changed = {}
    for name, objective in (("ur5_iiwa", "closed_form"), ("ur5_iiwa", "mlp"), ("dual_franka", "mlp")):
        system = load_system(name)
        kw = dict(time_model=f"{name}-toppra") if objective == "mlp" else {}
        fused = Solver(system, objective=objective, num_seeds=4, fused=True, device="cpu", **kw)._fused
        for kernel, block_dim in fused.cuda_kernels() + [(fused.kernel, 1)]:
            module = kernel.module
            before, hash_before = function_hashes(module, block_dim)
            options = module.resolve_options(wp.config, block_dim=block_dim)
            ModuleBuilder(module, options | {"output_arch": None, "block_dim": block_dim})
            after, hash_after = function_hashes(module, block_dim)
            changed[f"{module.name} at {block_dim} threads"] = dict(
                functions=sorted(k for k in before if before[k] != after.get(k)), module=hash_before != hash_after)
    print("RESULT" + json.dumps(changed))
''')


def test_fused_kernel_hashes_do_not_change_when_their_functions_are_built():
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT")][-1]
    changed = json.loads(line[len("RESULT"):])
    assert len(changed) == 6, changed  # three solvers, their CUDA kernel and their CPU kernel
    for kernel, c in changed.items():
        assert c["functions"] == [] and not c["module"], f"{kernel}: {c}"
