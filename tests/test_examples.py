"""The scripts in examples/ run as a user runs them: a fresh interpreter, exit status 0, the line that says they
worked (each runs at its own small size on the CPU)."""

import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize(("script", "args", "success"), [
    ("01_solve_one_view.py", [], r"success: True"),
    ("02_solve_batch.py", [], r"success: [1-9][0-9]*% of \d+ problems"),
    ("03_own_urdfs.py", [], r"success: True"),
    ("04_train_time_model.py", ["{tmp}"], r"success: True"),
    ("05_scan_sequence.py", [], r"success: True"),
    ("06_gpu_benchmark.py", ["--device", "cpu", "--seeds", "4"], r"\| closed_form \| 4 \| [0-9.]+ \| [0-4]/4 \|"),
])
def test_example_runs(script, args, success, tmp_path):
    cmd = [sys.executable, os.path.join(ROOT, "examples", script), *(a.format(tmp=tmp_path) for a in args)]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout + run.stderr
    assert re.search(rf"^{success}$", run.stdout, re.MULTILINE), run.stdout
    if script == "04_train_time_model.py":
        assert (tmp_path / "model.pt").is_file()
