"""The host's side of a solve's transfers (``HostIO``): host mirrors, as on CUDA, checked on the CPU device."""

import numpy as np
import warp as wp

from warp_etaik._src.ik.buffers import HostIO


def _arrays(P=3, dof=13, cols=14):
    target = wp.zeros((P, 2), dtype=wp.transform, device="cpu")
    q_start = wp.zeros((P, dof), dtype=wp.float32, device="cpu")
    gathered = wp.zeros((P, dof + cols), dtype=wp.float32, device="cpu")
    return target, q_start, gathered


def test_mirrors_copy_in_and_out_and_keep_no_alias():
    target, q_start, gathered = _arrays()
    io = HostIO(target, q_start, gathered, mirrored=True)
    rng = np.random.default_rng(0)
    t, q = rng.normal(size=(3, 2, 7)), rng.normal(size=(3, 13))
    io.upload(t, q)
    np.testing.assert_array_equal(target.numpy(), t.astype(np.float32))
    np.testing.assert_array_equal(q_start.numpy(), q.astype(np.float32))
    io._views[1][...] = 0.0  # the mirror is its own memory: the device buffer keeps the upload
    np.testing.assert_array_equal(q_start.numpy(), q.astype(np.float32))
    g = rng.normal(size=gathered.shape).astype(np.float32)
    gathered.assign(g)
    out = io.download()
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, g.astype(np.float64))
    gathered.zero_()
    np.testing.assert_array_equal(out, g.astype(np.float64))  # a copy, not a view of what the next solve writes


def test_without_mirrors_the_buffers_are_written_in_place():
    target, q_start, gathered = _arrays()
    io = HostIO(target, q_start, gathered)
    assert not io.mirrored  # the CPU device's default
    q = np.arange(39, dtype=np.float64).reshape(3, 13)
    io.upload(np.zeros((3, 2, 7)), q)
    np.testing.assert_array_equal(q_start.numpy(), q.astype(np.float32))
    out = io.download()
    gathered.fill_(1.0)
    assert np.all(out == 0.0)
