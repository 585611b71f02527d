"""The bundled pretrained time models: they load for their system, refuse the other, and rank
fresh TOPPRA-labelled pairs like TOPPRA does."""

import os

import numpy as np
import pytest

from warp_etaik import TimeModel, load_system
from warp_etaik.scan import default_model_path
from warp_etaik.timing import execution_time


@pytest.mark.parametrize(("name", "labels", "enable"), [("ur5_iiwa", "toppra", ()), ("dual_franka", "toppra", ()),
                                                     ("ur5_iiwa", "trajopt", ("viewpoint_sphere",))])
def test_bundled_model_ranks_like_toppra(name, labels, enable):
    path = default_model_path(name, labels=(labels,))
    if path is None:
        pytest.skip(f"no bundled {labels} model for {name}")
    system = load_system(name, enable=enable)
    model = TimeModel.load(path, system=system, device="cpu")
    assert model.collision_aware == (labels == "trajopt")
    if enable:  # a collision-aware model knows its obstacles: the system without them is another one
        with pytest.raises(ValueError, match="does not fit|system hash"):
            TimeModel.load(path, system=load_system(name))
    assert model.metrics["model"]["spearman"] >= 0.99
    q0 = system.sample_configurations(300, seed=777)
    q1 = system.sample_configurations(300, seed=778)
    t = execution_time(system, q0, q1, method="toppra")
    pred = model.predict(q0, q1)
    from scipy.stats import spearmanr

    assert spearmanr(pred, t).statistic >= 0.98
    assert np.mean(np.abs(pred - t)) < 0.1 * np.mean(t)
    other = load_system("dual_franka" if name == "ur5_iiwa" else "ur5_iiwa")
    with pytest.raises(ValueError, match="does not fit"):
        TimeModel.load(path, system=other)
    assert os.path.getsize(path) < 5_000_000
