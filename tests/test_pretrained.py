"""The bundled pretrained time models: they load for their system, refuse the other, and rank
fresh TOPPRA-labelled pairs like TOPPRA does; the Ruckig-trained ``dual_franka-ruckig`` predicts
jerk-limited times and drives a solve."""

import os

import numpy as np
import pytest

from warp_etaik import TimeModel, load_system
from warp_etaik._src.time.timing import execution_time
from warp_etaik.apps.scan import default_model_path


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


def test_bundled_ruckig_model_fits_dual_franka(dual_franka):
    """``dual_franka-ruckig``: a bundled name like the others, trained on Ruckig labels, within 1% (mean relative
    error) of ``execution_time(method="ruckig")`` on fresh uniform pairs and within 5 ms on short moves."""
    from scipy.stats import spearmanr

    from warp_etaik._src.time.time_model import bundled_model_names, bundled_model_path
    from warp_etaik.apps.experiments import _model_path

    name = "dual_franka-ruckig"
    assert name in bundled_model_names()
    path = bundled_model_path(name)
    assert _model_path(name) == path  # what --model of `warp-etaik evaluate` and `scan` resolves
    assert os.path.getsize(path) < 1_500_000
    model = TimeModel.load(name, system=dual_franka, device="cpu")
    assert model.training_info["labels"]["method"] == "ruckig"
    assert model.base == "closed_form"
    m = model.metrics
    assert m["model"]["rank_acc"] > m["distance"]["rank_acc"]
    assert m["model"]["mape_pct"] < 5.0
    q0 = dual_franka.sample_configurations(200, seed=901)
    q1 = dual_franka.sample_configurations(200, seed=902)
    t = execution_time(dual_franka, q0, q1, method="ruckig")
    pred = model.predict(q0, q1)
    assert np.mean(np.abs(pred - t) / t) < 0.01  # measured: 0.02% on 2,000 such pairs
    assert spearmanr(pred, t).statistic >= 0.99
    # short moves, where an IK solve looks for goals: absolute error
    lo, hi = dual_franka.lower, dual_franka.upper
    near = np.clip(q0 + np.random.default_rng(903).normal(0.0, 0.1, q0.shape), lo, hi)
    t_near = execution_time(dual_franka, q0, near, method="ruckig")
    assert np.mean(np.abs(model.predict(q0, near) - t_near)) < 0.005
    with pytest.raises(ValueError, match="does not fit"):
        TimeModel.load(name, system=load_system("ur5_iiwa"))


def test_solver_with_bundled_ruckig_model(dual_franka):
    """``Solver(objective="mlp", time_model="dual_franka-ruckig")`` solves on the CPU with 8 seeds, and the time it
    reports for each answer is the Ruckig time of the move to it."""
    from warp_etaik import Solver

    solver = Solver(dual_franka, objective="mlp", time_model="dual_franka-ruckig", num_seeds=8, device="cpu", seed=0)
    assert solver.time_term.model.training_info["labels"]["method"] == "ruckig"
    q_start = dual_franka.sample_configurations(3, seed=911)
    target = dual_franka.relative_pose(dual_franka.sample_configurations(3, seed=912))
    res = solver.solve(target, q_start)
    assert res.success.all()
    t = execution_time(dual_franka, q_start, res.q, method="ruckig")
    np.testing.assert_allclose(res.terms["time"], t, rtol=0.05, atol=0.01)
