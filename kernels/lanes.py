"""A seed's lanes: the threads of an aligned half warp on CUDA that share one seed's work, one thread on the CPU.

The fused kernel (``kernels/solve.py``) runs a seed's per-seed chains (the L-BFGS step, ``kernels.step_lanes``; the
pose polish, ``kernels.polish``) with a joint a lane over :data:`CUDA_LANES` threads. These are the lanes'
primitives: a sum and a maximum over the half warp by a butterfly of shuffles (each level combines the same two
values on both lanes of a pair, so every lane ends with the same bits), and the half warp's barrier (memory written
by one lane is visible to the others after it). On the CPU a block is one thread, its lanes 1: each is the identity
(a no-op), and the functions that call them branch on the lane count at compile time (``wp.static``), so no
shuffle is ever compiled for one lane.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

#: Lanes a seed takes on CUDA: a half warp (the joints of both bundled systems, 13 and 14, one a lane).
CUDA_LANES = 16

_LANE_SUM16 = """
#if defined(__CUDA_ARCH__)
    const unsigned int mask = 0xffffu << (threadIdx.x & 16u);
    float s = x;
    s += __shfl_xor_sync(mask, s, 8, 16);
    s += __shfl_xor_sync(mask, s, 4, 16);
    s += __shfl_xor_sync(mask, s, 2, 16);
    s += __shfl_xor_sync(mask, s, 1, 16);
    return s;
#else
    return x;
#endif
"""

_LANE_MAX16 = """
#if defined(__CUDA_ARCH__)
    const unsigned int mask = 0xffffu << (threadIdx.x & 16u);
    float s = x;
    s = fmaxf(s, __shfl_xor_sync(mask, s, 8, 16));
    s = fmaxf(s, __shfl_xor_sync(mask, s, 4, 16));
    s = fmaxf(s, __shfl_xor_sync(mask, s, 2, 16));
    s = fmaxf(s, __shfl_xor_sync(mask, s, 1, 16));
    return s;
#else
    return x;
#endif
"""

_LANE_SYNC16 = """
#if defined(__CUDA_ARCH__)
    __syncwarp(0xffffu << (threadIdx.x & 16u));
#endif
    return x;
"""


@wp.func_native(_LANE_SUM16)
def lane_sum16(x: float) -> float:
    """The sum of ``x`` over the 16 threads of this thread's half warp, the same bits on each (CUDA; all 16 must
    call it together). On the CPU ``x`` itself: a CPU block is one thread, whose lanes are 1."""
    ...


@wp.func_native(_LANE_MAX16)
def lane_max16(x: float) -> float:
    """The largest ``x`` over the 16 threads of this thread's half warp (CUDA; all 16 call it together); the CPU:
    ``x``."""
    ...


@wp.func_native(_LANE_SYNC16)
def lane_sync16(x: int) -> int:
    """The barrier of this thread's half warp (CUDA ``__syncwarp`` over its 16 threads, which all call it): the
    memory each wrote before it is visible to the others after it. Returns ``x`` (the CPU: nothing else)."""
    ...
