"""Copies of global-memory rows into a shared tile in the background, for a block to overlap loads with products.

A block that multiplies by weights streamed from global memory (L2) spends most of each product waiting for the
chunk's loads when it loads and then multiplies (``wp.tile_load`` into shared memory returns when the chunk is
there). Here the block starts the copy of the next chunk, multiplies the chunk it has, and waits for the next one
only when it needs it:

:func:`bulk_copy_func` (``bulk_copy``) copies whole rows, contiguous in both places (the destination's rows as long as
the source's), into one half of a two-half buffer, completing on that half's barrier. On sm_90 and later one thread
issues a single bulk copy (``cp.async.bulk``, the tensor memory accelerator: the SM's load/store units stay free and
no registers are held) and :func:`bulk_wait` waits on the half's ``mbarrier`` (a phase a use); on sm_80 to sm_89
every thread copies its 16-byte pieces (``cp.async.cg``) and the wait is for its copy groups; on older devices and
on the CPU the copy is done on return by every thread's share and the wait does nothing (a block barrier after the
wait then makes it visible). :func:`bulk_init` sets the two barriers up (a block barrier must follow it) and
:func:`bulk_release` invalidates them when the stream is done.

Every thread of the block calls these functions together, with its thread index ``t`` of ``nt``. A block barrier
must separate the last reads of a half from the copy that overwrites it.

Requirements (met by the callers' layouts): the copied bytes of a row a multiple of 16; the source rows
(``src.strides[0]``) and the destination rows 16-byte aligned, and so the tiles' base addresses (Warp aligns
shared tiles to 16 bytes); the barrier tile two 8-byte words.
"""

import warp as wp

_BULK_INIT = r"""
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)
    if (t == 0) {
        const unsigned int b = (unsigned int)__cvta_generic_to_shared(bars.data.ptr);
        asm volatile("mbarrier.init.shared::cta.b64 [%0], 1;\n" :: "r"(b) : "memory");
        asm volatile("mbarrier.init.shared::cta.b64 [%0], 1;\n" :: "r"(b + 8) : "memory");
        asm volatile("fence.mbarrier_init.release.cluster;\n" ::: "memory");
    }
#endif
"""

_BULK_RELEASE = r"""
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)
    if (t == 0) {
        const unsigned int b = (unsigned int)__cvta_generic_to_shared(bars.data.ptr);
        asm volatile("mbarrier.inval.shared::cta.b64 [%0];\n" :: "r"(b) : "memory");
        asm volatile("mbarrier.inval.shared::cta.b64 [%0];\n" :: "r"(b + 8) : "memory");
    }
#endif
"""

_BULK_COPY = r"""
    const long long row_bytes = (long long)src.strides[0];
    const char* g = reinterpret_cast<const char*>(src.data) + (long long)row0 * row_bytes;
    char* s = reinterpret_cast<char*>(dst.data.ptr) + (long long)dst_row0 * row_bytes;
    const long long bytes = (long long)rows * row_bytes;
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)
    if (t == 0) {
        const unsigned int sa = (unsigned int)__cvta_generic_to_shared(s);
        const unsigned int b = (unsigned int)__cvta_generic_to_shared(bars.data.ptr) + 8u * (unsigned int)half;
        const unsigned int n = (unsigned int)bytes;
        asm volatile("fence.proxy.async.shared::cta;\n" ::: "memory");
        asm volatile("mbarrier.arrive.expect_tx.shared::cta.b64 _, [%0], %1;\n" :: "r"(b), "r"(n) : "memory");
        asm volatile("cp.async.bulk.shared::cluster.global.mbarrier::complete_tx::bytes [%0], [%1], %2, [%3];\n"
                     :: "r"(sa), "l"(g), "r"(n), "r"(b) : "memory");
    }
#elif defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 800)
    for (long long i = 16 * (long long)t; i < bytes; i += 16 * (long long)nt) {
        const unsigned int sa = (unsigned int)__cvta_generic_to_shared(s + i);
        asm volatile("cp.async.cg.shared.global [%0], [%1], 16;\n" :: "r"(sa), "l"(g + i) : "memory");
    }
    asm volatile("cp.async.commit_group;\n" ::: "memory");
#else
    for (long long i = 16 * (long long)t; i < bytes; i += 16 * (long long)nt)
        for (int b = 0; b < 16; ++b)
            s[i + b] = g[i + b];
#endif
"""

_BULK_WAIT = r"""
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)
    const unsigned int b = (unsigned int)__cvta_generic_to_shared(bars.data.ptr) + 8u * (unsigned int)half;
    const unsigned int p = (unsigned int)phase;
    asm volatile("{\n\t.reg .pred P1;\n\tLAB_WAIT:\n\t"
                 "mbarrier.try_wait.parity.shared::cta.b64 P1, [%0], %1;\n\t"
                 "@P1 bra DONE;\n\tbra LAB_WAIT;\n\tDONE:\n\t}\n" :: "r"(b), "r"(p) : "memory");
#elif defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 800)
    if (newer != 0)
        asm volatile("cp.async.wait_group 1;\n" ::: "memory");
    else
        asm volatile("cp.async.wait_group 0;\n" ::: "memory");
#endif
"""


@wp.func_native(_BULK_INIT)
def bulk_init(bars: wp.tile(dtype=wp.int64, shape=(2,), storage="shared"), t: int):
    """Set up the two halves' barriers in ``bars`` (2,) int64 shared (sm_90 and later; nothing elsewhere). All
    threads call it; a block barrier must follow before the first :func:`bulk_copy_func` copy."""
    ...


@wp.func_native(_BULK_RELEASE)
def bulk_release(bars: wp.tile(dtype=wp.int64, shape=(2,), storage="shared"), t: int):
    """Invalidate the two barriers (sm_90 and later; nothing elsewhere) once every wait on them is done, so that
    their memory may hold other tiles (or barriers set up again) after them. A block barrier must precede it."""
    ...


@wp.func_native(_BULK_WAIT)
def bulk_wait(bars: wp.tile(dtype=wp.int64, shape=(2,), storage="shared"), half: int, phase: int,
              newer: int):
    """Wait until the copy into ``half`` has landed: its ``phase``-th completion's parity (``phase`` = uses of the
    half so far, mod 2) on sm_90 and later; on sm_80 to sm_89 this thread's copy groups but the newest one (where
    ``newer``: a later copy was started since) or all of them; nothing on older devices and the CPU. The data is
    then visible to every thread that waited (below sm_90 after a block barrier)."""
    ...


_BULKS: dict = {}


def bulk_copy_func(dtype):
    """The ``@wp.func`` ``bulk_copy`` for ``dtype`` arrays and tiles (``wp.float16`` or ``wp.float32``; built once
    per dtype): ``bulk_copy(src, row0, rows, dst, dst_row0, bars, half, t, nt)`` starts copying rows ``row0 ..
    row0 + rows - 1`` of ``src`` (whole rows, ``src.strides[0]`` bytes each) into rows ``dst_row0 ..`` of the shared
    tile ``dst`` (rows of the same length), completing on barrier ``half`` of ``bars``."""
    fn = _BULKS.get(dtype)
    if fn is not None:
        return fn
    DT = dtype

    def bulk_copy(
        src: wp.array2d(dtype=DT),  # (rows_src, C) contiguous rows of C elements (C * element bytes % 16 == 0)
        row0: int,  # first source row
        rows: int,  # rows to copy
        dst: wp.tile(dtype=DT, shape=(1, 1), storage="shared"),  # rows of C elements (any shape: a template)
        dst_row0: int,  # first destination row
        bars: wp.tile(dtype=wp.int64, shape=(2,), storage="shared"),  # the halves' barriers
        half: int,  # the barrier the copy completes on
        t: int,  # this thread's index in the block
        nt: int,  # the block's threads
    ):
        ...

    # a name of its own per dtype (one name and signature in a module would replace each other)
    bulk_copy.__name__ = bulk_copy.__qualname__ = f"bulk_copy_{DT.__name__}"
    fn = _BULKS[dtype] = wp.func_native(_BULK_COPY)(bulk_copy)
    return fn
