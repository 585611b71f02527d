"""SolverConfig, the enums of its closed sets and the error classes."""

import dataclasses

import numpy as np
import pytest

from warp_etaik import EtaikError, InputError, InputTypeError, LineSearch, Objective, Select, Solver, SolverConfig


def test_config_checks_every_field_and_names_it():
    for kw, match in ((dict(num_seeds=0), "num_seeds"), (dict(num_seeds=2.0), r"num_seeds .* \(a float\)"),
                      (dict(position_tolerance=-1.0), "position_tolerance"), (dict(objective="fast"), "objective"),
                      (dict(time_line_search="quadratic"), "time_line_search"),
                      (dict(line_search_scales=(0.5, -1.0)), "line_search_scales")):
        with pytest.raises(InputError, match=match):
            SolverConfig(**kw)
    with pytest.raises(InputTypeError, match="fused"):
        SolverConfig(fused="yes")
    assert issubclass(InputError, ValueError) and issubclass(InputTypeError, TypeError)
    assert issubclass(InputError, EtaikError) and issubclass(InputTypeError, EtaikError)


def test_enums_take_their_strings():
    c = SolverConfig(objective="closed_form", time_line_search="linear")
    assert c.objective is Objective.CLOSED_FORM and c.objective == "closed_form"
    assert c.time_line_search is LineSearch.LINEAR and Select("time") is Select.TIME
    assert SolverConfig(objective="pose").objective is Objective.NONE  # the older name of the pose-only objective
    assert dataclasses.is_dataclass(c) and c == SolverConfig(objective=Objective.CLOSED_FORM, time_line_search="linear")
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.num_seeds = 3


def test_replace_and_presets():
    c = SolverConfig().replace(num_seeds=12)
    assert c.num_seeds == 12
    with pytest.raises(InputTypeError, match=r"unknown Solver option\(s\) \['seeds'\]"):
        c.replace(seeds=3)
    p = SolverConfig.paper()
    assert (p.objective, p.num_seeds, p.position_tolerance, p.rotation_tolerance) == (Objective.MLP, 2048, 5e-3, 5e-2)
    r = SolverConfig.curobo(num_seeds=8)
    assert r.num_seeds == 8 and r.mppi_particles == 25 and r.line_search_scales == (0.1, 0.3, 0.7, 1.0)


def test_solver_from_config_equals_solver_from_keywords(ur5_iiwa):
    q_t = ur5_iiwa.sample_configurations(2, seed=3)
    q_s = ur5_iiwa.sample_configurations(2, seed=4)
    target = ur5_iiwa.relative_pose(q_t)
    config = SolverConfig(objective="closed_form", num_seeds=8, lbfgs_iters=10)
    a = Solver(ur5_iiwa, config, device="cpu").solve(target, q_s)
    b = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=8, lbfgs_iters=10).solve(target, q_s)
    c = Solver(ur5_iiwa, SolverConfig(num_seeds=99), device="cpu", objective="closed_form", num_seeds=8,
               lbfgs_iters=10)
    np.testing.assert_array_equal(a.q, b.q)
    assert c.config == config and c.num_seeds == 8
    with pytest.raises(InputTypeError, match="config must be a SolverConfig"):
        Solver(ur5_iiwa, {"num_seeds": 8})
