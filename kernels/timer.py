"""An in-kernel stage clock for profiling builds: the SM's cycle counter and the GPU's nanosecond timer.

Profiling variants of a kernel (``kernels.solve.solve_kernel(profile=True)``) add the cycles between block barriers
to slots of a float64 array from one thread of one block; the production builds compile none of it. On the CPU
device both clocks read 0, so a profiling build runs there with all slots 0.
"""

import warp as wp

_CYCLES = """
#if defined(__CUDA_ARCH__)
    return (double)clock64();
#else
    return 0.0;
#endif
"""

_NANOSECONDS = """
#if defined(__CUDA_ARCH__)
    unsigned long long t;
    asm volatile("mov.u64 %0, %%globaltimer;" : "=l"(t));
    return (double)t;
#else
    return 0.0;
#endif
"""


@wp.func_native(_CYCLES)
def cycles() -> wp.float64:
    """The SM's cycle counter (``clock64``), 0 on the CPU."""
    ...


@wp.func_native(_NANOSECONDS)
def nanoseconds() -> wp.float64:
    """The GPU's global timer [ns] (``%globaltimer``), 0 on the CPU."""
    ...


@wp.func
def lap(prof: wp.array(dtype=wp.float64), slot: int, last: wp.float64, on: int) -> wp.float64:
    """Add the cycles since ``last`` to ``prof[slot]`` where ``on`` and return the clock now (``last`` elsewhere)."""
    if on == 0:
        return last
    now = cycles()
    prof[slot] = prof[slot] + (now - last)
    return now


@wp.func
def tally(prof: wp.array(dtype=wp.float64), slot: int, value: wp.float64, on: int):
    """Add ``value`` to ``prof[slot]`` where ``on`` (a count, or cycles measured elsewhere)."""
    if on != 0:
        prof[slot] = prof[slot] + value
