"""Solve one relative target of the bundled UR5 + iiwa cell with the learned execution-time model.

The target is the relative pose (tool TCP in the reference TCP frame) of a random collision-free
configuration; the solver looks for a configuration that reaches it from ``q_start`` with the shortest
execution time, then the move is timed with TOPP-RA.

    python examples/01_solve_one_view.py
"""

import numpy as np

import warp_etaik as we
from warp_etaik.time import execution_time

system = we.load_system("ur5_iiwa")
q_start = system.sample_configurations(1, seed=0)
target = system.relative_pose(system.sample_configurations(1, seed=1))  # (1, 7) [x y z qx qy qz qw]

solver = we.Solver(system, objective="mlp", time_model="ur5_iiwa-toppra", num_seeds=32)
result = solver.solve(target, q_start)

t = execution_time(system, q_start, result.q, method="toppra")
print(f"success: {bool(result.success[0])}")
print(f"position error: {1e3 * result.position_error[0]:.4f} mm, rotation error: {result.rotation_error[0]:.2e} rad")
print(f"TOPP-RA time of the move: {float(np.asarray(t)[0]):.3f} s (solve {result.compute_time:.2f} s)")
