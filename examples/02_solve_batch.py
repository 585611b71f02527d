"""Solve a batch of random reachable problems in one call with the exact closed-form time term.

Each problem: a random collision-free start and the relative pose of another random collision-free
configuration. Prints the success rate and the mean TOPP-RA time of the moves to the solutions.

    python examples/02_solve_batch.py
"""

import numpy as np

import warp_etaik as we
from warp_etaik.time import execution_time

problems = 8
system = we.load_system("dual_franka")
q_start = system.sample_configurations(problems, seed=101)
target = system.relative_pose(system.sample_configurations(problems, seed=202))  # (P, 7)

solver = we.Solver(system, objective="closed_form", num_seeds=16)
result = solver.solve(target, q_start)  # one solve for all P problems

t = np.asarray(execution_time(system, q_start, result.q, method="toppra"))
print(f"success: {result.success.mean():.0%} of {problems} problems")
print(f"mean TOPP-RA time: {t[result.success].mean():.3f} s (solve {result.compute_time:.2f} s)")
