"""Shared fixtures: systems are loaded once per session; Warp runs on its CPU device."""

import os

import numpy as np
import pytest
import warp as wp

wp.config.quiet = True

ERD = None
for root in (os.environ.get("EXAMPLE_ROBOT_DATA", ""),):
    if root and os.path.isdir(root):
        ERD = root


def example_robot_data_dir():
    """Folder of the example-robot-data package's robots (a third-party URDF set), or None."""
    import glob
    import sys

    for p in sys.path:
        hits = glob.glob(os.path.join(p, "cmeel.prefix", "share", "example-robot-data", "robots"))
        if hits:
            return hits[0]
    return None


@pytest.fixture(scope="session")
def dual_franka():
    from warp_etaik import load_system

    return load_system("dual_franka")


@pytest.fixture(scope="session")
def ur5_iiwa():
    from warp_etaik import load_system

    return load_system("ur5_iiwa")


@pytest.fixture(scope="session", params=["dual_franka", "ur5_iiwa"])
def system(request):
    return request.getfixturevalue(request.param)


@pytest.fixture(scope="session")
def third_party():
    """Panda (reference) + UR5 (tool) from example-robot-data: package:// meshes, fixed joints, extra links."""
    from warp_etaik import DualArmSystem

    d = example_robot_data_dir()
    if d is None:
        pytest.skip("example-robot-data is not installed (pip install -e .[dev])")
    return DualArmSystem.from_urdf(
        os.path.join(d, "panda_description", "urdf", "panda.urdf"),
        os.path.join(d, "ur_description", "urdf", "ur5_robot.urdf"),
        reference_tcp="panda_hand_tcp",
        tool_tcp="tool0",
        reference_base=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        tool_base=[1.0, 0.1, 0.0, 0.0, 0.0, 1.0, 0.0],
        reference_limits={"acceleration": [10.0] * 7},
        tool_limits={"acceleration": [5.0] * 6},
        name="erd_panda_ur5",
    )


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def tiled_launches(monkeypatch):
    """The kernels launched with ``wp.launch_tiled`` during the test, in order."""
    import warp as wp

    launched, launch_tiled = [], wp.launch_tiled
    monkeypatch.setattr(wp, "launch_tiled", lambda kernel, **kw: launched.append(kernel) or launch_tiled(kernel, **kw))
    return launched
