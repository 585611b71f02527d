"""``kernels.async_copy``: whole rows copied into one half of a shared buffer in the background, in the
double-buffered stream the network's products use (``kernels.mlp_block``): chunk g + 1 is started into one half
while chunk g, waited for on its half's barrier, is read from the other (on sm_90 one bulk copy a chunk and an
``mbarrier`` a half, a phase a use). Each chunk read back must be exactly its source rows, whole. On the CPU with
one thread a block and with several (``wp.config.enable_cpu_blocks``: each thread copies its share, so a wrong
share shows), and on CUDA where a GPU is present, where a missing wait, a wrong phase or a missing barrier shows as
another chunk's rows or as the poison the buffer starts with. The snippets' PTX is assembled for sm_75, sm_80 and
sm_90 without a GPU (the three branches of each: plain copies, ``cp.async``, bulk copies)."""

import numpy as np
import pytest
import warp as wp

from warp_etaik.kernels.async_copy import bulk_copy_func, bulk_init, bulk_wait
from warp_etaik.kernels.lbfgs import block_barrier

TK, WPAD, CHUNKS = 8, 32, 5  # rows a chunk, the rows' length, chunks streamed
TK2 = 2 * TK
POISON = -7.0

_BULK_KERNELS: dict = {}


def bulk_stream_kernel(dtype):
    if dtype in _BULK_KERNELS:
        return _BULK_KERNELS[dtype]
    DT = dtype
    bulk_copy = bulk_copy_func(DT)

    @wp.kernel(enable_backward=False, module="unique")
    def stream(src: wp.array2d(dtype=DT),  # (CHUNKS TK + 3, WPAD) source rows
               row_off: int,  # the stream's first source row
               # outputs
               seen: wp.array3d(dtype=DT)):  # (CHUNKS, 2 TK, WPAD) the whole buffer as each chunk is read
        _i, t = wp.tid()
        nt = wp.block_dim()
        buf = wp.tile_full(shape=(TK2, WPAD), value=DT(POISON), dtype=DT, storage="shared")
        bars = wp.tile_zeros(shape=2, dtype=wp.int64, storage="shared")
        bulk_init(bars, t)
        block_barrier()
        bulk_copy(src, row_off, TK, buf, 0, bars, 0, t, nt)
        for g in range(CHUNKS):
            newer = int(0)  # noqa: UP018 (a Warp variable assigned in a branch)
            if g + 1 < CHUNKS:
                bulk_copy(src, row_off + (g + 1) * TK, TK, buf, ((g + 1) % 2) * TK, bars, (g + 1) % 2, t, nt)
                newer = 1
            bulk_wait(bars, g % 2, (g // 2) % 2, newer)
            block_barrier()
            wp.tile_store(seen[g], buf)
            block_barrier()  # the half read is free for chunk g + 2

    _BULK_KERNELS[dtype] = stream
    return stream


def devices():
    out = [("cpu", 1), ("cpu", 16)]
    if wp.is_cuda_available():
        out += [("cuda:0", 64), ("cuda:0", 256)]
    return out


@pytest.mark.parametrize("device, threads", devices())
@pytest.mark.parametrize("dtype", [wp.float16, wp.float32])
def test_streamed_chunks_arrive_whole_and_in_their_half(device, threads, dtype, monkeypatch):
    if device == "cpu" and threads > 1:
        monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    np_dt = np.float16 if dtype is wp.float16 else np.float32
    rows = CHUNKS * TK + 3
    src_np = (np.arange(rows * WPAD).reshape(rows, WPAD) % 1000).astype(np_dt)
    src = wp.array(src_np, dtype=dtype, device=device)
    seen = wp.zeros((CHUNKS, 2 * TK, WPAD), dtype=dtype, device=device)
    wp.launch_tiled(bulk_stream_kernel(dtype), dim=[1], inputs=[src, 3], outputs=[seen], block_dim=threads,
                    device=device)
    s = seen.numpy()
    for g in range(CHUNKS):
        half = (g % 2) * TK
        np.testing.assert_array_equal(s[g, half:half + TK], src_np[3 + g * TK:3 + (g + 1) * TK], err_msg=f"chunk {g}")


try:  # Warp internals: without them the offline build is skipped, not the module
    _ARCHS = set(getattr(wp._src.context.runtime, "nvrtc_supported_archs", set()))
except AttributeError:
    _ARCHS = set()


@pytest.mark.parametrize("arch", [75, 80, 90])
def test_copies_assemble_for_each_branch(arch, tmp_path):
    """NVRTC builds the stream kernel to a cubin for ``arch`` (ptxas checks the inline PTX of its branch)."""
    if arch not in _ARCHS:
        pytest.skip(f"Warp's NVRTC does not build sm_{arch}")
    k = bulk_stream_kernel(wp.float16)
    m = k.module
    m.get_module_identifier(block_dim=64)
    name = m._get_compile_output_name(None, output_arch=arch, use_ptx=False, block_dim=64)
    m._compile(None, str(tmp_path), name, output_arch=arch, use_ptx=False, options=m.resolved_options[64])
    assert (tmp_path / name).stat().st_size > 0
