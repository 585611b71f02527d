"""The fused tile kernel of the time MLP (kernels/mlp_tile.py) against TimeModel.network_with_input_grad (CPU).

Kernel builds (3 to 10 s each to compile on two CPU cores): silu with the prefetching weight stream (with and
without the backward pass), gelu without it for a 14-DoF input, softplus, tanh and mish at width 128, and the time
term's default (with and without);
depth is a runtime loop count, so depth 5 and depth 1 share a build.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp

from warp_etaik._src.time.time_model import TimeModel
from warp_etaik.kernels import mlp_tile

ROWS = 16  # rows per block of the builds tested here


def _model(dof, depth, activation, seed):
    torch.manual_seed(seed)
    m = TimeModel(dof, width=256, depth=depth, activation=activation)
    with torch.no_grad():  # bias magnitudes like a trained net's, so the activations are not all near 0
        for p in m.parameters():
            p.mul_(1.5)
    return m


def _reference(model, x):
    """float64 torch: (y (B,), dy/dx (B, n_in))."""
    m64 = TimeModel(model.dof, width=model.width, depth=model.depth, activation=model.activation).double()
    m64.load_state_dict({k: v.double() for k, v in model.state_dict().items()})
    y, g = m64.network_with_input_grad(torch.as_tensor(x, dtype=torch.float64))
    return y.numpy(), g.numpy()


def _check(tm, model, batch, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (batch, 6 * model.dof)).astype(np.float32)
    y_ref, g_ref = _reference(model, x)
    # outputs are views of larger arrays whose extra rows hold a sentinel: the kernel must not write past the batch
    y_big = wp.full(batch + ROWS, 7.0, dtype=wp.float32, device="cpu")
    g_big = wp.full((batch + ROWS, 6 * model.dof), 7.0, dtype=wp.float32, device="cpu")
    y, g = y_big[:batch], g_big[:batch]
    tm(wp.array(x, dtype=wp.float32, device="cpu"), y, g)
    yn, gn = y_big.numpy(), g_big.numpy()
    assert np.all(yn[batch:] == 7.0) and np.all(gn[batch:] == 7.0)
    # float32 products over 256-long sums: relative errors of a few 1e-7 of the output's scale
    assert np.abs(yn[:batch] - y_ref).max() <= 1e-5 * max(1.0, np.abs(y_ref).max())
    assert np.abs(gn[:batch] - g_ref).max() <= 1e-5 * max(np.abs(g_ref).max(), 1e-3)
    return yn[:batch], gn[:batch]


@pytest.mark.parametrize("depth", [5, 1])
def test_silu_matches_torch_float64(depth):
    model = _model(13, depth, "silu", seed=depth)
    tm = mlp_tile.TileMLP(model, "cpu", rows=ROWS, chunk=32, block_dim=64, prefetch=True)
    assert tm.precision == "fp32" and tm.kin == 96 and tm.np == 80
    for batch in (37, ROWS, 1):  # not a multiple of the block rows, exactly one block, a single row
        _check(tm, model, batch, seed=batch)
    # a second call into the same outputs gives the same numbers (the scratch buffer is reused)
    y1, g1 = _check(tm, model, 37, seed=37)
    y2, g2 = _check(tm, model, 37, seed=37)
    assert np.array_equal(y1, y2) and np.array_equal(g1, g2)
    # the forward-only build: the same values bit for bit, the gradient output untouched
    x = np.random.default_rng(37).uniform(-1.0, 1.0, (37, 6 * model.dof)).astype(np.float32)
    y3 = wp.zeros(37, dtype=wp.float32, device="cpu")
    g3 = wp.full((37, 6 * model.dof), 7.0, dtype=wp.float32, device="cpu")
    tm(wp.array(x, dtype=wp.float32, device="cpu"), y3, g3, with_grad=False)
    assert np.array_equal(y3.numpy(), y1) and np.all(g3.numpy() == 7.0)


def test_other_activation_and_input_size_without_prefetch():
    model = _model(14, 3, "gelu", seed=11)  # 84 inputs: padded to 96 (forward K) and 96 (gradient columns)
    tm = mlp_tile.TileMLP(model, "cpu", rows=ROWS, chunk=32, block_dim=32, prefetch=False)
    assert tm.kin == 96 and tm.np == 96
    _check(tm, model, 50, seed=5)


@pytest.mark.parametrize("activation", ["softplus", "tanh", "mish"])
def test_remaining_activations(activation):
    """The builds of the activations not covered above (a narrow net keeps their compiles short)."""
    torch.manual_seed(7)
    model = TimeModel(13, width=128, depth=2, activation=activation)
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(1.5)
    y, g = _check(mlp_tile.TileMLP(model, "cpu", rows=ROWS, chunk=32, block_dim=32), model, 21, seed=2)
    assert np.ptp(y) > 0 and np.abs(g).max() > 0  # (against float64 autograd in _check) and not degenerate


def test_arguments_are_checked():
    model = _model(13, 2, "silu", seed=0)
    with pytest.raises(ValueError, match="multiple of chunk"):
        mlp_tile.mlp_tile_kernel(78, 256, rows=16, chunk=48)
    with pytest.raises(ValueError, match="exceeds width"):
        mlp_tile.mlp_tile_kernel(300, 256)
    with pytest.raises(ValueError, match="activation"):
        mlp_tile.mlp_tile_kernel(78, 256, activation="relu")
    tm = mlp_tile.TileMLP(model, "cpu", rows=ROWS, block_dim=64)  # nothing compiles before a launch
    x = wp.zeros((4, 78), dtype=wp.float32, device="cpu")
    with pytest.raises(ValueError, match="need x"):
        tm(x, wp.zeros(4, dtype=wp.float32, device="cpu"), wp.zeros((4, 77), dtype=wp.float32, device="cpu"))
    assert mlp_tile.shared_bytes(32, 256, 32) == 4 * (2 * 32 * 256 + 32 * 256 + 2 * 256)


def test_time_term_tile_backend_matches_torch_and_solves(ur5_iiwa):
    """TimeTermMLP(backend="tile") against the torch backend (value and d/dq, residual closed-form base), and a
    solve with it: a Warp graph (no torch), on the CPU device too."""
    from warp_etaik import Solver
    from warp_etaik._src.time.mlp_term import TimeTermMLP

    torch.manual_seed(3)
    model = TimeModel.for_system(ur5_iiwa, width=256, depth=5, base="closed_form")
    q = ur5_iiwa.sample_configurations(40, seed=6)
    model.fit_normalization(q[:20], q[20:], np.linspace(0.5, 2.5, 20))
    model.eval()
    rows, dof = 19, ur5_iiwa.dof
    out = {}
    for backend in ("torch", "tile"):
        term = TimeTermMLP(model, backend=backend)
        term.prepare(ur5_iiwa, "cpu")
        assert term.uses_torch == (backend == "torch") and term.precision_for(rows) == "fp32"
        value = wp.zeros(rows, dtype=wp.float32, device="cpu")
        grad = wp.zeros((rows, dof), dtype=wp.float32, device="cpu")
        q1, q0 = (wp.array(a.astype(np.float32), device="cpu") for a in (q[21:21 + rows], q[:1]))
        term(q1, q0, rows, True, value, grad)
        out[backend] = value.numpy().copy(), grad.numpy().copy()
        only = wp.zeros(rows, dtype=wp.float32, device="cpu")
        term(q1, q0, rows, False, only, grad)  # value only (line-search trials): the same value
        np.testing.assert_array_equal(only.numpy(), out[backend][0])
    np.testing.assert_allclose(out["tile"][0], out["torch"][0], rtol=1e-5, atol=1e-5)
    g = out["torch"][1]
    assert np.abs(g).max() > 0.01
    np.testing.assert_allclose(out["tile"][1], g, rtol=1e-4, atol=1e-5 * np.abs(g).max())
    with pytest.raises(ValueError, match="bf16"):
        TimeTermMLP(model, backend="tile", precision="bf16")

    target = ur5_iiwa.relative_pose(q[2:4])
    solver = Solver(ur5_iiwa, objective=TimeTermMLP(model, backend="tile"), num_seeds=8, lbfgs_iters=5,
                    use_graph=True)
    solver.solve(target[::-1], q[1::-1])  # eager warm-up and capture
    res = solver.solve(target, q[:2])
    assert res.info["graph"] == "warp" and np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.terms["time"]))
    np.testing.assert_allclose(res.terms["time"], model.predict(q[:2], res.q), rtol=1e-3)
