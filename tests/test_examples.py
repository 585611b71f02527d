"""The scripts in examples/ run as a user runs them: a fresh interpreter, exit status 0, a success line."""

import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize(("script", "success"), [("solve_one_view.py", r"success: True"),
                                                 ("solve_batch.py", r"success: [1-9][0-9]*% of \d+ problems")])
def test_example_runs(script, success):
    run = subprocess.run([sys.executable, os.path.join(ROOT, "examples", script)], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert re.search(rf"^{success}$", run.stdout, re.MULTILINE), run.stdout
