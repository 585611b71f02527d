# ruff: noqa: E501 (SAMPLE is ptxas output as printed)
"""tools/kernel_resources.py: the fused kernel's registers, stack frame and spills from ``ptxas -v``.

The parser is checked on ptxas's own output format (a fixed sample with known numbers); the end-to-end check
builds the closed-form fused kernel for sm_90 and asserts what the inlined cost is for: the kernel calls no cost
function (only the L-BFGS step remains a device function) and its stack frame stays far below the 18.6 KB
that a called cost needed. Skipped without Warp's sm_90 NVRTC or a ``ptxas``.
"""

import os
import shutil
import sys

import pytest
import warp as wp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))

import kernel_resources as kr  # noqa: E402

SAMPLE = """ptxas info    : 194 bytes gmem
ptxas info    : Compiling entry function 'solve_d13_5d1c19a3_cuda_kernel_forward' for 'sm_90'
ptxas info    : Function properties for solve_d13_5d1c19a3_cuda_kernel_forward
    18592 bytes stack frame, 23340 bytes spill stores, 3412 bytes spill loads
ptxas info    : Used 255 registers, used 1 barriers, 18592 bytes cumulative stack size, 512 bytes smem
ptxas info    : Compile time = 33297.445 ms
ptxas info    : Function properties for _ZN63_INTERNAL_00000000_32_wp_solve_d13_019e6c8c_2f1dd20_cu_027d0ebd12polish_row_0E14Chain_f3c96043N2wp7array_tINS1_11transform_tIfEEEE
    0 bytes stack frame, 120 bytes spill stores, 108 bytes spill loads
ptxas info    : Function properties for _ZN63_INTERNAL_00000000_32_wp_solve_d13_019e6c8c_2f1dd20_cu_027d0ebd25solve_rows_step_row_d13_0EiiN2wp7array_tIfEE
    0 bytes stack frame, 76 bytes spill stores, 88 bytes spill loads
"""


def test_parse_ptxas_reads_entry_and_device_functions():
    funcs = kr.parse_ptxas(SAMPLE)
    assert [kr.short_name(f["name"]) for f in funcs] == [
        "solve_d13_5d1c19a3_cuda_kernel_forward", "polish_row_0", "solve_rows_step_row_d13_0"]
    entry, polish, step = funcs
    assert entry["entry"] and not polish["entry"] and not step["entry"]
    assert (entry["registers"], entry["stack_bytes"], entry["spill_store_bytes"], entry["spill_load_bytes"]) == (
        255, 18592, 23340, 3412)
    assert polish["registers"] is None
    assert (polish["stack_bytes"], polish["spill_store_bytes"], polish["spill_load_bytes"]) == (0, 120, 108)
    assert (step["spill_store_bytes"], step["spill_load_bytes"]) == (76, 88)


SASS = """\t//## File "/site/warp/native/array.h", line 1208 inlined at "/repo/kernels/pose.py", line 73
\t//## File "/repo/kernels/pose.py", line 73 inlined at "/repo/kernels/cost.py", line 128
\t//## File "/repo/kernels/cost.py", line 128 inlined at "/repo/kernels/solve.py", line 664
\t//## File "/repo/kernels/solve.py", line 664
        /*331d0*/                   ULDC UR18, c[0x0][0x85c] ;
.L_x_2996:
        /*331e0*/                   LDL R30, [R1+0x338]                (*"SpillRefill"*);
        /*331f0*/               @!P0 STL [R1+0x2d4], R10               (*"SpillRefill"*);
\t//## File "/repo/kernels/solve.py", line 646
        /*33200*/                   STL.64 [R1+0x10], R12 ;
        /*33210*/                   FFMA R3, R4, R5, R6 ;
"""


def test_local_memory_lines_follow_the_inlining_chain():
    """nvdisasm -gi output (the format of its line info, shortened paths): each instruction counts under the
    innermost and the outermost Python frame of the line info before it; header frames are skipped, predicated and
    wide local stores count, and those marked as spills and refills are counted apart."""
    lm = kr.local_memory_lines(SASS)
    assert lm["inner"] == {"pose.py:73": [1, 1, 2, 3], "solve.py:646": [0, 1, 0, 2]}
    assert lm["outer"] == {"solve.py:664": [1, 1, 2, 3], "solve.py:646": [0, 1, 0, 2]}


def test_short_name_of_unmangled_and_mangled_names():
    assert kr.short_name("plain_kernel") == "plain_kernel"
    assert kr.short_name("_ZN3foo7bar_bazEv") == "bar_baz"
    assert kr.short_name("_ZN2wp6detail4stepEi") == "step"  # the last component of a nested name


wp.init()
_NVRTC_90 = 90 in getattr(wp._src.context.runtime, "nvrtc_supported_archs", set())
_PTXAS = shutil.which("ptxas")


@pytest.mark.skipif(not (_NVRTC_90 and _PTXAS), reason="needs Warp's sm_90 NVRTC and the CUDA toolkit's ptxas")
def test_fused_kernel_calls_no_cost_function():
    rows = kr.kernel_resources("ur5_iiwa", "closed_form", 90, _PTXAS)
    assert len(rows) == 1 and rows[0]["block_dim"] == 256
    funcs = rows[0]["functions"]
    entries = [f for f in funcs if f["entry"]]
    assert len(entries) == 1
    called = sorted(kr.short_name(f["name"]) for f in funcs if not f["entry"])
    # the cost and the polish are inlined at their call sites: only the L-BFGS step remains a device function
    assert len(called) == 1 and "step_lanes_step" in called[0], called
    assert entries[0]["stack_bytes"] < 8192, entries[0]  # a called cost: 18.6 KB (struct arguments on the stack)
    # the sphere pairs', obstacles' and tie-breaker's branches spilled their sums at every join: 1,336 bytes with
    # them, 544 with selects; 112 with the step's joints over a half warp instead of 13-wide vectors (ptxas 13.0)
    assert entries[0]["stack_bytes"] <= 256, entries[0]
