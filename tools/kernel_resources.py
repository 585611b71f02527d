"""Registers, stack frame and spills of the fused solve's CUDA kernels, from ``ptxas -v``, without a GPU.

    python tools/kernel_resources.py --objectives closed_form mlp --arch 90 [--json FILE]

For each objective it builds a fused ``Solver`` on the CPU, generates the kernel as CUDA launches it
(``FusedSolve.cuda_kernels``: block size and, with the time network, precision) as PTX with Warp's NVRTC, and
assembles that PTX with the CUDA toolkit's ``ptxas -v`` (``--ptxas``, default the one on ``PATH``). The entry's
registers a thread, its stack frame (bytes a thread of local memory: struct copies, call arguments and spills) and
spill bytes are what decide how much of each per-row chain waits on local memory; each device function the kernel
still calls is listed too. A ``ptxas`` older than Warp's NVRTC rejects the PTX's ``.version``: the tool then
rewrites that line to the version the ``ptxas`` names and retries (the instructions are the same).

With ``--sass`` the kernel is built with Warp's line info and its cubin disassembled (``nvdisasm -c -gi``,
``--nvdisasm``, default the one on ``PATH`` or the ``nvidia-cuda-nvdisasm`` wheel's): its local-memory
instructions (``LDL``, ``STL``: spill refills and stores, and the stack's struct copies) are counted by the
kernel-body statement they run under (the stage: MPPI, the L-BFGS loop, the polish, the final evaluation) and by
the innermost source line, from the line info's inlining chain. The counts are static (instructions in the code,
not how often they run): they say which chains touch the stack frame at all.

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


_LOC = re.compile(r'"([^"]+)", line (\d+)')
_INSTRUCTION = re.compile(r"/\*[0-9a-f]{4,}\*/\s+(?:@!?U?P\w+\s+)?([A-Z][A-Z0-9_]*)")


def local_memory_lines(sass: str) -> dict:
    """Local-memory instructions of ``nvdisasm -c -gi`` output by source line: ``{"outer": {...}, "inner": {...}}``,
    each ``{"file.py:line": [loads, stores, spills, instructions]}`` for the outermost and the innermost Python
    frame of every instruction's line info (``//## File "...", line N [inlined at "...", line M]`` before it;
    frames in Warp's C++ headers are skipped); ``spills`` are the loads and stores nvdisasm marks as register
    spills and refills, the others are the stack's arrays and struct copies."""
    out: dict = {"outer": {}, "inner": {}}
    frames: list = []
    pending: list = []
    in_loc = False
    for line in sass.splitlines():
        if line.lstrip().startswith("//##"):
            if not in_loc:
                pending = []
            pending += _LOC.findall(line)
            in_loc = True
            continue
        m = _INSTRUCTION.search(line)
        if not m:
            continue
        if in_loc:
            frames, in_loc = pending, False
        py = [f"{os.path.basename(f)}:{n}" for f, n in frames if f.endswith(".py")]
        op = m.group(1)
        local = op in ("LDL", "STL")
        spill = local and "SpillRefill" in line
        for key, where in (("inner", py[0] if py else "?"), ("outer", py[-1] if py else "?")):
            row = out[key].setdefault(where, [0, 0, 0, 0])
            row[3] += 1
            if local:
                row[0 if op == "LDL" else 1] += 1
                row[2] += int(spill)
    return out


def find_nvdisasm() -> str | None:
    """``nvdisasm`` on ``PATH``, else the ``nvidia-cuda-nvdisasm`` wheel's (``nvidia/cu*/bin/nvdisasm``)."""
    found = shutil.which("nvdisasm")
    if found:
        return found
    try:
        import nvidia
    except ImportError:
        return None
    for root in getattr(nvidia, "__path__", []):
        for sub in sorted(os.listdir(root), reverse=True):
            cand = os.path.join(root, sub, "bin", "nvdisasm")
            if os.path.isfile(cand):
                return cand
    return None


def assemble(ptx_path: str, arch: int, ptxas: str, cubin: str | None = None) -> str:
    """``ptxas -v`` of ``ptx_path`` for ``sm_<arch>`` (its stderr; the code to ``cubin`` if given); an unsupported
    ``.version`` is lowered once."""
    cmd = [ptxas, "-v", f"-arch=sm_{arch}", ptx_path, "-o", cubin or os.devnull]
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


def kernel_resources(system_name: str, objective: str, arch: int, ptxas: str, nvdisasm: str | None = None
                     ) -> list[dict]:
    """The resources of each CUDA kernel of a fused ``objective`` solve of ``system_name``; with ``nvdisasm`` also
    its local-memory instructions by source line (``local_memory``, see :func:`local_memory_lines`: build with
    ``wp.config.lineinfo`` on for the lines)."""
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
            cubin = os.path.join(d, "kernel.cubin") if nvdisasm else None
            funcs = parse_ptxas(assemble(os.path.join(d, name), arch, ptxas, cubin))
            row = dict(system=system_name, objective=objective, kernel=kernel.key, block_dim=int(block_dim),
                       arch=arch, functions=funcs)
            if nvdisasm:
                r = subprocess.run([nvdisasm, "-c", "-gi", cubin], capture_output=True, text=True)
                if r.returncode != 0:
                    raise RuntimeError(f"nvdisasm failed: {r.stderr[-800:]}")
                row["local_memory"] = local_memory_lines(r.stdout)
        rows.append(row)
    return rows


def _source_line(where: str) -> str:
    """The source statement ending at ``file.py:line`` under ``kernels/`` (lines before it joined until its
    parentheses balance; empty when not found)."""
    name, _, n = where.rpartition(":")
    try:
        with open(os.path.join(ROOT, "kernels", name)) as f:
            lines = f.read().splitlines()
        k = int(n) - 1
        text = lines[k].strip()
    except (OSError, ValueError, IndexError):
        return ""
    while text.count("(") < text.count(")") and k > 0:
        k -= 1
        text = lines[k].strip() + " " + text
    return text


def print_local_memory(row: dict, top: int) -> None:
    """The ``--sass`` tables of one kernel: its local-memory instructions by stage and by innermost line."""
    lm = row["local_memory"]
    loads, stores, spills, total = (sum(v[i] for v in lm["outer"].values()) for i in range(4))
    print(f"\n{row['objective']}, {row['block_dim']} threads: {loads} LDL and {stores} STL ({spills} of them spills "
          f"and refills) of {total} instructions (static counts)")
    for key, title in (("outer", "kernel-body statement (stage)"), ("inner", "innermost source line")):
        print(f"LDL | STL | spills | instructions | {title}")
        rows = sorted(lm[key].items(), key=lambda kv: -(kv[1][0] + kv[1][1]))
        for where, (ld, st, sp, n) in rows[:top]:
            if ld + st:
                print(f"{ld} | {st} | {sp} | {n} | {where} {_source_line(where)[:100]}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--objectives", nargs="+", default=["closed_form", "mlp"])
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability (90: H100, H200)")
    p.add_argument("--ptxas", default=None, help="ptxas executable (default: the one on PATH)")
    p.add_argument("--json", default=None, help="write the numbers here")
    p.add_argument("--sass", action="store_true", help="also count local-memory instructions by source line")
    p.add_argument("--nvdisasm", default=None, help="nvdisasm executable (default: PATH, then the nvidia wheel's)")
    p.add_argument("--top", type=int, default=12, help="source lines listed per --sass table")
    a = p.parse_args(argv)
    ptxas = a.ptxas or shutil.which("ptxas")
    if not ptxas:
        p.error("no ptxas on PATH (the CUDA toolkit's; or name it with --ptxas)")
    nvdisasm = None
    if a.sass:
        nvdisasm = a.nvdisasm or find_nvdisasm()
        if not nvdisasm:
            p.error("--sass needs nvdisasm (the CUDA toolkit's, or pip install nvidia-cuda-nvdisasm; or --nvdisasm)")

    import warp as wp

    wp.config.quiet = True
    wp.config.lineinfo = bool(a.sass)  # (the line info changes the module's hash, not its code)
    wp.init()
    rows = [r for obj in a.objectives for r in kernel_resources(a.system, obj, a.arch, ptxas, nvdisasm)]
    print(f"sm_{a.arch}, {a.system}: the fused solve's CUDA kernels (ptxas -v; bytes a thread)")
    print("objective | block | function | registers | stack frame | spill stores | spill loads")
    for r in rows:
        for f in sorted(r["functions"], key=lambda f: not f["entry"]):
            label = "kernel" if f["entry"] else short_name(f["name"])
            regs = "-" if f["registers"] is None else f["registers"]
            print(f"{r['objective']} | {r['block_dim']} | {label} | {regs} | {f['stack_bytes']} | "
                  f"{f['spill_store_bytes']} | {f['spill_load_bytes']}")
    for r in rows:
        if "local_memory" in r:
            print_local_memory(r, a.top)
    if a.json:
        tmp = a.json + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(dict(arch=a.arch, warp=wp.config.version, rows=rows), fh, indent=1)
        os.replace(tmp, a.json)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    sys.exit(main())
