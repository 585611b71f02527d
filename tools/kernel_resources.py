"""Registers, stack frame and spills of the fused solve's CUDA kernels, from ``ptxas -v``, without a GPU.

    python tools/kernel_resources.py --objectives closed_form mlp --arch 90 [--json FILE]

For each objective it builds a fused ``Solver`` on the CPU, generates the kernel as CUDA launches it
(``FusedSolve.cuda_kernels``: block size and, with the time network, precision) as PTX with Warp's NVRTC, and
assembles that PTX with the CUDA toolkit's ``ptxas -v`` (``--ptxas``, default the one on ``PATH``). The entry's
registers a thread, its stack frame (bytes a thread of local memory: struct copies, call arguments and spills) and
spill bytes are what decide how much of each per-row chain waits on local memory; each device function the kernel
still calls is listed too. A ``ptxas`` older than Warp's NVRTC rejects the PTX's ``.version``: the tool then
rewrites that line to the version the ``ptxas`` names and retries (the instructions are the same).

Prints a table and, with ``--json``, writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_VERSION = re.compile(r"Unsupported \.version (\d+\.\d+); current version is '(\d+\.\d+)'")
_FUNC = re.compile(r"(?:Compiling entry function|Function properties for) '?([^'\s]+)'?")
_STACK = re.compile(r"(\d+) bytes stack frame, (\d+) bytes spill stores, (\d+) bytes spill loads")
_REGS = re.compile(r"Used (\d+) registers")


def parse_ptxas(text: str) -> list[dict]:
    """``[{name, entry, registers, stack_bytes, spill_store_bytes, spill_load_bytes}]`` from ``ptxas -v`` output,
    in its order (``registers`` is None for device functions: ptxas reports registers per entry function)."""
    funcs: dict[str, dict] = {}
    cur = None
    for line in text.splitlines():
        m = _FUNC.search(line)
        if m:
            cur = funcs.setdefault(m.group(1), dict(name=m.group(1), entry=False, registers=None, stack_bytes=0,
                                                    spill_store_bytes=0, spill_load_bytes=0))
            cur["entry"] = cur["entry"] or "Compiling entry function" in line
            continue
        m = _STACK.search(line)
        if m and cur is not None:
            cur.update(stack_bytes=int(m.group(1)), spill_store_bytes=int(m.group(2)),
                       spill_load_bytes=int(m.group(3)))
        m = _REGS.search(line)
        if m and cur is not None:
            cur["registers"] = int(m.group(1))
    return list(funcs.values())


def short_name(mangled: str) -> str:
    """A device function's own name from its Itanium mangling (``_ZN<len><name>...<len><name>E...``: the last
    component of the nested name)."""
    if not mangled.startswith("_ZN"):
        return mangled
    pos, parts = 3, []
    while pos < len(mangled) and mangled[pos].isdigit():
        m = re.match(r"\d+", mangled[pos:])
        n = int(m.group(0))
        pos += len(m.group(0))
        parts.append(mangled[pos:pos + n])
        pos += n
    return parts[-1] if parts else mangled


def assemble(ptx_path: str, arch: int, ptxas: str) -> str:
    """``ptxas -v`` of ``ptx_path`` for ``sm_<arch>`` (its stderr); an unsupported ``.version`` is lowered once."""
    cmd = [ptxas, "-v", f"-arch=sm_{arch}", ptx_path, "-o", os.devnull]
    r = subprocess.run(cmd, capture_output=True, text=True)
    m = _VERSION.search(r.stderr)
    if r.returncode != 0 and m:
        with open(ptx_path) as f:
            text = f.read()
        with open(ptx_path, "w") as f:
            f.write(text.replace(f".version {m.group(1)}", f".version {m.group(2)}", 1))
        r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ptxas failed on {ptx_path}: {r.stderr[-800:]}")
    return r.stderr


def kernel_resources(system_name: str, objective: str, arch: int, ptxas: str) -> list[dict]:
    """The resources of each CUDA kernel of a fused ``objective`` solve of ``system_name``."""
    from warp_etaik import Solver, load_system

    system = load_system(system_name)
    kw = dict(time_model=f"{system_name}-toppra") if objective == "mlp" else {}
    solver = Solver(system, objective=objective, num_seeds=4, fused=True, device="cpu", **kw)
    rows = []
    for kernel, block_dim in solver._fused.cuda_kernels():
        m = kernel.module
        m.get_module_identifier(block_dim=block_dim)  # fills resolved_options[block_dim]
        with tempfile.TemporaryDirectory() as d:
            name = m._get_compile_output_name(None, output_arch=arch, use_ptx=True, block_dim=block_dim)
            m._compile(None, d, name, output_arch=arch, use_ptx=True, options=m.resolved_options[block_dim])
            funcs = parse_ptxas(assemble(os.path.join(d, name), arch, ptxas))
        rows.append(dict(system=system_name, objective=objective, kernel=kernel.key, block_dim=int(block_dim),
                         arch=arch, functions=funcs))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--objectives", nargs="+", default=["closed_form", "mlp"])
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability (90: H100, H200)")
    p.add_argument("--ptxas", default=None, help="ptxas executable (default: the one on PATH)")
    p.add_argument("--json", default=None, help="write the numbers here")
    a = p.parse_args(argv)
    ptxas = a.ptxas or shutil.which("ptxas")
    if not ptxas:
        p.error("no ptxas on PATH (the CUDA toolkit's; or name it with --ptxas)")

    import warp as wp

    wp.config.quiet = True
    wp.init()
    rows = [r for obj in a.objectives for r in kernel_resources(a.system, obj, a.arch, ptxas)]
    print(f"sm_{a.arch}, {a.system}: the fused solve's CUDA kernels (ptxas -v; bytes a thread)")
    print("objective | block | function | registers | stack frame | spill stores | spill loads")
    for r in rows:
        for f in sorted(r["functions"], key=lambda f: not f["entry"]):
            label = "kernel" if f["entry"] else short_name(f["name"])
            regs = "-" if f["registers"] is None else f["registers"]
            print(f"{r['objective']} | {r['block_dim']} | {label} | {regs} | {f['stack_bytes']} | "
                  f"{f['spill_store_bytes']} | {f['spill_load_bytes']}")
    if a.json:
        tmp = a.json + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(dict(arch=a.arch, warp=wp.config.version, rows=rows), fh, indent=1)
        os.replace(tmp, a.json)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    sys.exit(main())
