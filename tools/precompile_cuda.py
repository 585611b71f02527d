"""Build a CUDA kernel cache without a GPU: the cubins of every Warp module a command loads, for one CUDA arch.

    python tools/precompile_cuda.py --pack .warpcache.tar.xz            # the modules of bench_kernels' table
    python tools/precompile_cuda.py --arch 90 --cache .warpcache -- tools/profile_solve.py --device cpu ...

A fresh GPU machine compiles every module on first use: Warp's own kernels about 30 s, Newton's peers
(``newton.eval_fk``, ``newton.ik``'s articulation, objectives and tiled LM solve) about 140 s more on an H100
(measured with Warp 1.19.0; BENCHMARKS.md, "Cold compile time"). This tool runs a script on the
**CPU device** (small sizes: a module's hash does not depend on them; by default ``tools/bench_kernels.py``
with every item, objective and block variant at 20 rows) and, each time a Warp module is loaded for the CPU,
compiles the same module for ``sm_<arch>`` with NVRTC, at the block size the same launch has on CUDA, into
``<cache>/<warp version>/<module id>/``: where Warp looks for it on a GPU machine run with
``WARP_CACHE_PATH=<cache>``. There the loads print ``(cached)`` instead of ``(compiled)``. The fused solve's
kernel (``Solver(fused=True)``) runs with one thread a block on the CPU and, with the time network, in another
precision on CUDA: each fused solver the script builds also compiles the variant it launches on CUDA
(``FusedSolve.cuda_kernels``: 256 threads a block, with the network in half precision), and not
the one-thread build the CPU runs, which CUDA never loads. A module whose hash
differs on the GPU (another Warp or Newton version, other sources, another block size) is compiled there as
usual, so a stale cache costs only its carry (``--pack``: about 1 MB of xz for 17 MB of cubins).

The binaries are cubins (``<id>.sm<arch>.cubin``): what Warp loads when the CUDA driver is older than its
toolkit (for example driver 13.0 with the NVRTC 13.4 of Warp 1.19.0); with a newer driver Warp would look for
PTX and the cache would miss. The cache holds no CPU objects (CPU loads use Warp's usual cache). Run it with the
Warp and Newton versions installed on the GPU machine: the module hashes depend on them.

Prints a line a module (``compiled``, ``present``, ``missing`` with ``--check``, or ``failed``) and a summary,
and writes ``<cache>/<warp version>/precompile.json`` (modules, block sizes, seconds, versions, command).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import runpy
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: The default run: every module of ``tools/bench_kernels.py``'s table, with its block variants, and the peers.
DEFAULT_RUN = ["tools/bench_kernels.py", "--device", "cpu", "--items", "fk", "jacobian", "collision", "cost", "mlp",
               "solve", "--sizes", "20", "--objectives", "mlp", "pose-only", "distance", "closed_form",
               "--solve-repeats", "1", "--repeats", "1", "--warmup", "1", "--lbfgs-iters", "3", "--iters-lo", "1",
               "--torch-threads", "2", "--cost-block-threads", "64", "--step-threads", "32", "--term-threads", "32",
               "--collision-threads", "64"]


def _fused_solve_module(module) -> bool:
    """Whether ``module`` holds one of the fused solve's kernels (``kernels.solve.solve_kernel``'s cache)."""
    from warp_etaik.kernels import solve as ksolve

    return any(kernel.module is module for kernel, _ in ksolve._KERNELS.values())


class CudaPrecompiler:
    """While active, every CPU load of a Warp module also compiles it for ``sm_<arch>`` (a context manager).

    It wraps ``Module.load`` and ``wp.launch`` / ``wp.launch_tiled``: the outermost launch gives the block size
    of the CUDA build (its ``block_dim``, default 256), since the CPU runs blocks of one thread.

    Args:
        cache_dir: the versioned cache root (``<cache>/<warp version>``) the cubins go to.
        arch: CUDA compute capability, e.g. 90 for H100 and H200.
        check_only: only record whether each module's cubin is already there (compile nothing).
    """

    def __init__(self, cache_dir: str, arch: int, *, check_only: bool = False):
        self.cache_dir, self.arch, self.check_only = cache_dir, int(arch), bool(check_only)
        self.records: list[dict] = []
        self._seen: set[tuple[str, int]] = set()
        self._orig = None
        self._requested: int | None = None

    def paths(self, module, block_dim: int) -> tuple[str, str, str, str]:
        """(module id, its directory, binary path, meta path) of ``module`` at ``block_dim`` in the CUDA cache."""
        ident = module.get_module_identifier(block_dim=block_dim)
        mdir = os.path.join(self.cache_dir, ident)
        binary = module._get_compile_output_name(None, output_arch=self.arch, use_ptx=False, block_dim=block_dim)
        return ident, mdir, os.path.join(mdir, binary), os.path.join(mdir, module._get_meta_name(block_dim=block_dim))

    def _after_cpu_load(self, module, bd: int) -> None:
        if bd == 1 and _fused_solve_module(module):
            return  # the CPU's one-thread launch of the fused solve: CUDA runs it as cuda_kernels() names (below)
        key = (module.get_module_identifier(block_dim=bd), bd)  # (every launch loads; the paths only once a key)
        if key in self._seen:
            return
        self._seen.add(key)
        ident, mdir, binary, meta = self.paths(module, bd)
        rec = dict(module=module.name, id=ident, block_dim=bd)
        if os.path.exists(binary) and os.path.exists(meta):
            rec["status"] = "present"
        elif self.check_only:
            rec["status"] = "missing"
        else:
            t = time.perf_counter()
            try:
                module._compile(None, mdir, os.path.basename(binary), output_arch=self.arch, use_ptx=False,
                                options=module.resolved_options[bd])  # (filled by get_module_identifier(bd))
                rec["status"] = "compiled"
            except Exception as e:  # noqa: BLE001 - a module NVRTC cannot build is compiled on the GPU instead
                rec.update(status="failed", error=f"{type(e).__name__}: {e}"[:300])
            rec["seconds"] = round(time.perf_counter() - t, 2)
            for f in os.listdir(mdir) if os.path.isdir(mdir) else []:  # keep the binary and meta: the carry is small
                if not f.endswith((".cubin", ".meta")):
                    os.remove(os.path.join(mdir, f))
        self.records.append(rec)
        print(f"[precompile] {rec['status']:8s} {ident} block_dim={bd}" +
              (f" ({rec['seconds']:.1f} s)" if "seconds" in rec else "") +
              (f" {rec['error']}" if "error" in rec else ""), file=sys.stderr, flush=True)

    def __enter__(self):
        import inspect

        import warp
        from warp._src import context

        hook = self
        self._orig = dict(load=context.Module.load, launch=context.launch, launch_tiled=context.launch_tiled,
                          wp_launch=warp.launch, wp_launch_tiled=warp.launch_tiled)

        def scoped(fn):
            sig = inspect.signature(fn)

            def wrapper(*args, **kwargs):
                # the outermost launch names the block size the launch has on CUDA (the request, default 256);
                # on the CPU the module is built for block_dim=1, and wp.launch_tiled calls wp.launch with that
                if hook._requested is not None:
                    return fn(*args, **kwargs)
                bound = sig.bind(*args, **kwargs).arguments
                bd = bound.get("block_dim", bound.get("kwargs", {}).get("block_dim"))
                hook._requested = int(bd) if bd is not None and int(bd) > 0 else 256
                try:
                    return fn(*args, **kwargs)
                finally:
                    hook._requested = None

            return wrapper

        load_orig = self._orig["load"]

        def load(module, device, block_dim=None, *args, **kwargs):
            out = load_orig(module, device, block_dim, *args, **kwargs)
            if context.runtime.get_device(device).is_cpu and not args and not kwargs.get("binary_path"):
                bd = hook._requested
                if bd is None:  # an explicit load (wp.load_module, force_load): its block_dim as given
                    bd = block_dim if block_dim not in (None, 1) else module.options["block_dim"]
                hook._after_cpu_load(module, int(bd))
            return out

        context.Module.load = load
        # the project's fused solve launches its kernel with one thread a block on the CPU and with its own block
        # size (and, with the time network, another precision) on CUDA: compile those variants when it is built
        from warp_etaik._src.ik import fused

        self._fused_init = fused.FusedSolve.__init__
        init_orig = self._fused_init

        def fused_init(solve, *args, **kwargs):
            init_orig(solve, *args, **kwargs)
            if solve.device.is_cpu:
                for kernel, bd in solve.cuda_kernels():
                    hook._after_cpu_load(kernel.module, int(bd))

        fused.FusedSolve.__init__ = fused_init
        context.launch = warp.launch = scoped(self._orig["launch"])
        context.launch_tiled = warp.launch_tiled = scoped(self._orig["launch_tiled"])
        return self

    def __exit__(self, *exc):
        import warp
        from warp._src import context

        from warp_etaik._src.ik import fused

        o = self._orig
        fused.FusedSolve.__init__ = self._fused_init
        context.Module.load, context.launch, context.launch_tiled = o["load"], o["launch"], o["launch_tiled"]
        warp.launch, warp.launch_tiled = o["wp_launch"], o["wp_launch_tiled"]
        return False

    def summary(self) -> dict:
        count = collections.Counter(r["status"] for r in self.records)
        return dict(modules=len(self.records), **count,
                    compile_s=round(sum(r.get("seconds", 0.0) for r in self.records), 1))


def cache_root(cache: str, warp_version: str) -> str:
    """The versioned directory Warp uses for ``WARP_CACHE_PATH=cache`` (``<cache>/<version>``)."""
    return os.path.join(os.path.realpath(cache), warp_version)


def pack(root: str, path: str) -> int:
    """Write ``root`` (``<cache>/<version>``) as the xz tarball ``path`` (member names ``<version>/...``), atomically;
    returns its size in bytes. On the GPU: ``mkdir -p .warpcache && tar xJf <path> -C .warpcache``."""
    import tarfile

    tmp = path + ".tmp"
    with tarfile.open(tmp, "w:xz") as tar:
        tar.add(root, arcname=os.path.basename(root))
    os.replace(tmp, path)
    return os.path.getsize(path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                usage="%(prog)s [--arch N] [--cache DIR] [--check] [--pack FILE] [-- script.py args]")
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability (90: H100, H200)")
    p.add_argument("--cache", default=os.path.join(ROOT, ".warpcache"),
                   help="cache base directory, as WARP_CACHE_PATH on the GPU machine (default: .warpcache)")
    p.add_argument("--check", action="store_true", help="compile nothing; report which modules are missing")
    p.add_argument("--pack", default=None, help="then write the cache as this .tar.xz (e.g. .warpcache.tar.xz)")
    argv = sys.argv[1:] if argv is None else list(argv)
    i = argv.index("--") if "--" in argv else len(argv)
    a = p.parse_args(argv[:i])
    run = argv[i + 1:] or list(DEFAULT_RUN)
    script = run[0] if os.path.isabs(run[0]) else os.path.join(os.getcwd() if argv[i + 1:] else ROOT, run[0])
    if not os.path.isfile(script):
        p.error(f"no script {run[0]!r}")

    import warp as wp

    wp.init()
    archs = wp._src.context.runtime.nvrtc_supported_archs
    if int(a.arch) not in archs:
        p.error(f"this Warp's NVRTC cannot build sm_{a.arch} (it builds {sorted(archs)})")
    root = cache_root(a.cache, wp.config.version)
    os.makedirs(root, exist_ok=True)
    t0 = time.perf_counter()
    rc = 0
    with CudaPrecompiler(root, a.arch, check_only=a.check) as pre:
        saved = sys.argv[:], sys.path[:]
        sys.argv = [script, *run[1:]]
        sys.path.insert(0, os.path.dirname(script))
        try:
            runpy.run_path(script, run_name="__main__")
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        finally:
            sys.argv, sys.path[:] = saved
    info = dict(warp=wp.config.version, arch=a.arch, command=[os.path.relpath(script, ROOT), *run[1:]],
                script_rc=rc, wall_s=round(time.perf_counter() - t0, 1), date=time.strftime("%Y-%m-%d %H:%M"),
                summary=pre.summary())
    try:
        import newton

        info["newton"] = newton.__version__
    except ImportError:
        pass
    if not a.check:
        path = os.path.join(root, "precompile.json")
        old = json.load(open(path))["modules"] if os.path.exists(path) else []
        keep = {(r["id"], r["block_dim"]): r for r in old + [r for r in pre.records if r["status"] != "failed"]}
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(dict(info=info, modules=list(keep.values())), f, indent=1)
        os.replace(tmp, path)
    size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(root) for f in fs)
    print(f"\nWarp {info['warp']}, sm_{a.arch}, cache {root} ({size / 1e6:.1f} MB): " +
          ", ".join(f"{k} {v}" for k, v in info["summary"].items()) + f"; script exit {rc}, {info['wall_s']} s")
    if a.pack and not rc:
        print(f"packed {a.pack} ({pack(root, a.pack) / 1e6:.1f} MB)")
    return 1 if rc else (1 if a.check and info["summary"].get("missing") else 0)


if __name__ == "__main__":
    raise SystemExit(main())
