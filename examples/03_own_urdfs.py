"""Your own two arms as a dual-arm system: two URDFs, their base poses, TCP links and limits.

Here both URDFs are the bundled Panda's (any URDF works: ``package://`` meshes resolve against its folders or a
``package_map``); collision spheres are fitted to the URDFs' collision geometry on first load and cached.

    python examples/03_own_urdfs.py
"""

import json
import os

import warp_etaik as we
from warp_etaik.model import assets_dir

panda = os.path.join(assets_dir(), "robots", "panda")
limits = json.load(open(os.path.join(panda, "panda.json")))  # velocity / acceleration / jerk of the data sheet
arm_limits = {k: limits[k] for k in ("velocity", "acceleration", "jerk")}
system = we.DualArmSystem.from_urdf(
    os.path.join(panda, "panda.urdf"), os.path.join(panda, "panda.urdf"),
    reference_tcp="panda_tcp", tool_tcp="panda_tcp",
    reference_base=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    tool_base=[1.1, 0.1, 0.0, 0.0, 0.0, 1.0, 0.0],  # 1.1 m away, turned by pi about z
    reference_limits=arm_limits, tool_limits=arm_limits,
    reference_srdf=os.path.join(panda, "panda.srdf"), tool_srdf=os.path.join(panda, "panda.srdf"),
    name="my_cell")
print(f"{system.name}: {system.dof} joints, {system.num_spheres} collision spheres")

q_start = system.sample_configurations(1, seed=0)
target = system.relative_pose(system.sample_configurations(1, seed=1))
result = we.Solver(system, objective="closed_form", num_seeds=32).solve(target, q_start)
print(f"success: {bool(result.success[0])}")
