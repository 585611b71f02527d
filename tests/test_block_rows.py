"""A block's scratch rows in shared memory (``kernels/block_rows.py``): the views index the tile by the global
scratch's rows, calls of more rows get the global array, and the fused solve's answers do not change with them."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp
from sm90_code import generate_sm90, needs_sm90_code

from warp_etaik import Solver
from warp_etaik._src.ik import fused as fused_module
from warp_etaik.kernels.block_rows import history_bytes, row_bytes, rows_view_func, tile_address_vec3
from warp_etaik.kernels.mlp_block import shared_bytes

_view = rows_view_func(wp.vec3)
_ROWS = 4


@wp.kernel
def _through_view(base: int, n: int, glob: wp.array2d(dtype=wp.vec3), out: wp.array2d(dtype=wp.vec3),
                  used: wp.array(dtype=wp.int32)):
    """Write rows base .. base + n - 1 through the view, read them back through it and copy the tile out."""
    _, t = wp.tid()
    tile = wp.tile_zeros(shape=(_ROWS, 3), dtype=wp.vec3, storage="shared")
    a = _view(glob, tile_address_vec3(tile), _ROWS, base, n)
    for i in range(n):
        for j in range(3):
            a[base + i, j] = wp.vec3(float(base + i), float(j), 1.0)
    for i in range(n):
        for j in range(3):
            a[base + i, j] = a[base + i, j] + wp.vec3(0.0, 0.0, 1.0)  # read back what was written
    used[0] = int(n <= _ROWS)
    for i in range(_ROWS):
        for j in range(3):
            out[i, j] = wp.tile_extract(tile, i, j)


@pytest.mark.parametrize("base, n", [(0, 4), (8, 3), (8, 6)])
def test_view_maps_the_rows_onto_the_tile_or_the_global_array(base, n):
    glob = wp.zeros((16, 3), dtype=wp.vec3, device="cpu")
    out = wp.zeros((_ROWS, 3), dtype=wp.vec3, device="cpu")
    used = wp.zeros(1, dtype=wp.int32, device="cpu")
    wp.launch_tiled(_through_view, dim=[1], inputs=[base, n, glob], outputs=[out, used], block_dim=1, device="cpu")
    want = np.zeros((n, 3, 3), np.float32)
    want[:, :, 0] = np.arange(base, base + n)[:, None]
    want[:, :, 1] = np.arange(3)[None, :]
    want[:, :, 2] = 2.0
    g, o = glob.numpy(), out.numpy()
    if n <= _ROWS:  # the tile holds row base + i as its row i; the global rows stay untouched
        assert used.numpy()[0] == 1
        np.testing.assert_array_equal(o[:n], want)
        assert not g.any()
    else:  # the global array itself
        assert used.numpy()[0] == 0
        np.testing.assert_array_equal(g[base:base + n], want)
        assert not o.any()


def _problems(system, n, seed):
    return system.relative_pose(system.sample_configurations(n, seed=seed)), system.sample_configurations(
        n, seed=seed + 1000)


@pytest.mark.parametrize("threads", [1, 64])
def test_shared_rows_do_not_change_the_answers(ur5_iiwa, threads, monkeypatch):
    """Every evaluation of the solve in the block's shared rows (one seed an item: 4 trial rows, MPPI in chunks of
    4) and every item's L-BFGS history in shared memory, against the same solve in global memory, with one thread a
    block and with 64 sharing each stage: the same answers, bit for bit (only where the values live differs)."""
    target, q_start = _problems(ur5_iiwa, 2, seed=41)
    kw = dict(objective="closed_form", num_seeds=4, device="cpu", fused=True, lbfgs_iters=6, refine_iters=3,
              mppi_iters=2)
    schedule = fused_module.schedule

    def threaded(rows, **k):
        return dataclasses.replace(schedule(rows, **k), block_dim=threads)

    if threads > 1:
        monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    monkeypatch.setattr(fused_module, "schedule", threaded)
    monkeypatch.setattr(fused_module, "PLAIN_STAGE_ROWS", 4)
    shared = Solver(ur5_iiwa, **kw)
    shared._fused = fused_module.FusedSolve(shared, fused_module.fused_time_kind(shared.time_term), shared_rows=True)
    assert shared._fused.local == (fused_module.PLAIN_LOCAL_ROWS, 19, 68, 1, 6)  # an item's one history of 6
    a = shared.solve(target, q_start)
    assert a.info["schedule"]["scratch_rows"] <= fused_module.PLAIN_LOCAL_ROWS
    plain = Solver(ur5_iiwa, **kw)
    assert plain._fused.local is None  # the default: the global scratch
    b = plain.solve(target, q_start)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.cost, b.cost)
    np.testing.assert_array_equal(a.seed_index, b.seed_index)


def test_shared_rows_fit_beside_the_network():
    """``local_rows``: 32 rows and 16 seeds' histories (a work item's with 4 trials) without the network; with the
    256-wide half-precision network on an sm_90 block, 16 rows (32,512 bytes for `ur5_iiwa`'s 19 bodies and 68
    spheres) and one seed's history (704 bytes: four tiles of 16-byte multiples) beside its 195,872 bytes and the
    kernel's static shared memory; fewer on a device with less shared memory, none where nothing fits."""
    system = SimpleNamespace(body_names=[f"b{i}" for i in range(19)], num_spheres=68, dof=13)
    assert row_bytes(1, 19, 68) == 544 + 1_056 + 2 * 240  # 532, 1,044 and 228 bytes rounded up to 16
    assert row_bytes(16, 19, 68) == 16 * (19 * 28 + 87 * 12 + 2 * 19 * 12) == 32_512
    assert history_bytes(4, 6, 13) == 2 * 4 * 6 * 13 * 4 + 2 * 4 * 6 * 4 == 2_688
    assert history_bytes(1, 6, 13) == 2 * 320 + 2 * 32 == 704  # 312 and 24 bytes, each tile rounded up to 16
    assert fused_module.local_rows(system, None, cuda=True) == (32, 19, 68, 16, 6)
    assert fused_module.local_rows(system, None, cuda=True, trials=2, history=4)[3:] == (32, 4)
    model = SimpleNamespace(dof=13, width=256, activation="silu")
    key = fused_module.network_key(model, cuda=True, precision="fp16")
    rows, bodies, spheres, seeds, m = fused_module.local_rows(system, key, cuda=True)
    assert (rows, bodies, spheres, seeds, m) == (16, 19, 68, 1, 6)
    net = shared_bytes(key[3], 256, key[4], wp.float16, n_in=78)
    static = fused_module.static_shared(fused_module.BLOCK_MLP)
    assert static >= 2_144  # what the sm_90 cubin of the network's kernel declares
    assert net + row_bytes(16, 19, 68) + history_bytes(1, 6, 13) + static <= fused_module.SHARED_LIMITS[90]
    tight = net + static + row_bytes(4, 19, 68) + history_bytes(1, 6, 13)
    assert fused_module.local_rows(system, key, cuda=True, shared=tight)[::3] == (4, 1)
    assert fused_module.local_rows(system, key, cuda=True, shared=net + static + 800)[::3] == (0, 1)
    assert fused_module.local_rows(system, key, cuda=True, shared=net + static + 600) is None
    cpu_key = fused_module.network_key(model, cuda=False, precision="fp32")
    assert fused_module.local_rows(system, cpu_key, cuda=False)[::3] == (fused_module.MLP_ROWS, 4)


@needs_sm90_code
def test_cuda_kernel_shared_memory_is_what_local_rows_counts(ur5_iiwa, monkeypatch, tmp_path):
    """The sm_90 code of the fused MLP kernel as CUDA launches it (generated on the CPU, NVRTC not run): Warp's own
    total of the block's dynamic shared memory is the network's tiles, the cost's rows and the history that
    ``local_rows`` counts (229,088 bytes for `ur5_iiwa`), and with the kernel's static shared memory within what an
    sm_90 block may use."""
    solver = Solver(ur5_iiwa, objective="mlp", time_model="ur5_iiwa-toppra", num_seeds=20, device="cpu",
                    fused=True)
    solver._fused = fused_module.FusedSolve(solver, fused_module.fused_time_kind(solver.time_term), shared_rows=True)
    (kernel, block_dim), = solver._fused.cuda_kernels()
    generate_sm90(kernel.module, block_dim, tmp_path, monkeypatch)
    key = fused_module.network_key(solver.time_term.model, cuda=True, precision="fp16")
    rows, bodies, spheres, seeds, history = fused_module.local_rows(ur5_iiwa, key, cuda=True)
    want = (shared_bytes(key[3], key[1], key[4], wp.float16, n_in=78) + row_bytes(rows, bodies, spheres)
            + history_bytes(seeds, history, ur5_iiwa.dof))
    assert (rows, seeds) == (16, 1) and want == 229_088
    assert kernel.adj.get_total_required_shared() == want
    assert want + fused_module.static_shared(block_dim) <= fused_module.SHARED_LIMITS[90]
