"""``kernels/solve_rows.py``: the fused solve's fixed-joint-count row functions give the generic functions' results
(``kernels.time``'s distance row) on random inputs, on the CPU device. (The fused solve's closed form:
tests/test_time_lanes.py; its L-BFGS step and time addition: tests/test_step_lanes.py.)"""

import numpy as np
import warp as wp

from warp_etaik.kernels import time as ktime
from warp_etaik.kernels.solve_rows import row_funcs

D = 13
F = row_funcs(D)


@wp.kernel
def _distance_rows(q: wp.array2d(dtype=wp.float32), q_start: wp.array2d(dtype=wp.float32),
                   vmax: wp.array(dtype=wp.float32), amax: wp.array(dtype=wp.float32),
                   tv: wp.array(dtype=wp.float32), tg: wp.array2d(dtype=wp.float32),
                   tv_ref: wp.array(dtype=wp.float32), tg_ref: wp.array2d(dtype=wp.float32)):
    r = wp.tid()
    F.distance_row(q, r, q_start, r, vmax, tv, tg)
    ktime.distance_row(q, r, q_start, r, vmax, amax, 1.0, 0.02, 1e-3, 0, tv_ref, tg_ref)


def _arr(a, dtype=wp.float32):
    return wp.array(np.ascontiguousarray(a), dtype=dtype, device="cpu")


def test_distance_row_equals_the_generic_row():
    rng = np.random.default_rng(0)
    R = 32
    q = _arr(rng.uniform(-2, 2, (R, D)).astype(np.float32))
    q0 = _arr(rng.uniform(-2, 2, (R, D)).astype(np.float32))
    vmax = _arr(rng.uniform(1, 3, D).astype(np.float32))
    amax = _arr(rng.uniform(5, 15, D).astype(np.float32))
    out = [wp.zeros(R, device="cpu"), wp.zeros((R, D), device="cpu"), wp.zeros(R, device="cpu"),
           wp.zeros((R, D), device="cpu")]
    wp.launch(_distance_rows, dim=R, inputs=[q, q0, vmax, amax], outputs=out, device="cpu")
    np.testing.assert_allclose(out[0].numpy(), out[2].numpy(), rtol=1e-6)
    np.testing.assert_allclose(out[1].numpy(), out[3].numpy(), rtol=1e-5, atol=1e-7)
    assert np.all(out[0].numpy() > 0)
