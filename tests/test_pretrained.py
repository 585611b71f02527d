"""The bundled pretrained time models: they load for their system, refuse the other, and rank
fresh TOPPRA-labelled pairs like TOPPRA does."""

import os

import numpy as np
import pytest

from warp_etaik import TimeModel, load_system
from warp_etaik.scan import default_model_path
from warp_etaik.timing import execution_time


@pytest.mark.parametrize("name", ["ur5_iiwa", "dual_franka"])
def test_bundled_model_ranks_like_toppra(name):
    path = default_model_path(name)
    if path is None:
        pytest.skip(f"no bundled model for {name}")
    system = load_system(name)
    model = TimeModel.load(path, system=system, device="cpu")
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
