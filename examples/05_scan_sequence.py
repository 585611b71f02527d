"""A short scan: three views around the held object, ETA-IK only, without the Newton simulation.

The Python form of ``warp-etaik scan --views 3 --num-seeds 16 --top-k 2 --compare --no-simulate``: each
view is solved from the configuration reached at the previous one, the candidates are chained by dynamic
programming, and the executed scan is timed with TOPP-RA. Writes report.json and plots into a temporary folder.

    python examples/05_scan_sequence.py
"""

import tempfile

from warp_etaik.apps.scan import ScanConfig, run_scan

with tempfile.TemporaryDirectory() as out:
    cfg = ScanConfig(views=3, compare=(), num_seeds=16, top_k=2, simulate=False, out=out, progress=False)
    report = run_scan(cfg)

row = report["summary"][0]
print(f"success: {row['success']}")
print(f"scan time (TOPP-RA, {row['executed']} plan): {row['toppra_total']:.3f} s; IK solves {row['solve_time']:.1f} s")
