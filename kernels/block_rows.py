"""A block's scratch rows in shared memory, seen as the arrays the cost's and the L-BFGS step's functions take.

The fused solve's cost (``kernels.solve``'s ``evaluate``) writes each staged row's body transforms ``X``, its sphere
and body-bound centres ``C`` and the force and moment sums ``F``, ``M``, and reads them back in dependent chains:
each arm's chain of products reads the transform its predecessor wrote, each pair group reads its spheres' centres,
the subtree pass walks the bodies backwards through the sums the pair groups added atomically. In global memory
every such read waits for a round trip to L2 (an atomic leaves no copy in the SM's L1, and the chains are too
short to hide it). A block that holds its rows in shared memory waits tens of cycles instead.

The kernel allocates a shared tile of ``rows`` (RS) rows for each array at its start and takes the tiles'
addresses (:func:`tile_address_transform`, ``_vec3``, ``_float``); :func:`rows_view_func` then gives, for a
call staging rows ``base .. base + n - 1``, an array over the tile whose row ``base + i`` is the tile's row ``i``
(its pointer ``base`` rows before the tile), so that the cost's functions index it by the same rows as the global
scratch. A call that stages more rows than the tile holds gets the global array itself. Only where the values live
changes, not the arithmetic: on the CPU (whose tiles sit in a static arena) the answers are bit for bit those of
the global arrays.

The same views hold a work item's L-BFGS history (``s``, ``y``, ``rho``, ``alpha`` of each seed, read back at every
step's two-loop recursion, one pair after another) in shared tiles of as many seeds as the item has, for the
duration of a stage (each stage starts from a fresh history).
"""

import warp as wp

_TILE_ADDRESS = "return (uint64_t)(tile.data.ptr);"

_FUNCS: dict = {}


@wp.func_native(_TILE_ADDRESS)
def tile_address_transform(tile: wp.tile(dtype=wp.transform, shape=(1, 1), storage="shared")) -> wp.uint64:  # any shape
    """The address of a shared tile of transforms."""
    ...


@wp.func_native(_TILE_ADDRESS)
def tile_address_vec3(tile: wp.tile(dtype=wp.vec3, shape=(1, 1), storage="shared")) -> wp.uint64:  # any shape
    """The address of a shared tile of 3-vectors."""
    ...


@wp.func_native(_TILE_ADDRESS)
def tile_address_float(tile: wp.tile(dtype=wp.float32, shape=(1, 1), storage="shared")) -> wp.uint64:  # any shape
    """The address of a shared tile of float32."""
    ...


def rows_view_func(dtype, ndim: int = 2):
    """``rows_view(arr, tile, rows, base, n)``: for a call staging rows ``base .. base + n - 1`` of the global
    scratch ``arr`` of ``dtype`` and ``ndim`` dimensions (2: (R, C); 3: (R, A, C)), an array over the shared tile at
    address ``tile`` (``rows`` rows of the same shape) whose rows ``base .. base + rows - 1`` are the tile's, where
    ``n <= rows`` and ``tile`` is not 0; else ``arr`` itself (built once per dtype and ndim)."""
    key = ("view", dtype, int(ndim))
    fn = _FUNCS.get(key)
    if fn is not None:
        return fn
    DT = dtype
    SIZE = wp.types.type_size_in_bytes(DT)

    if ndim == 2:
        @wp.func(name=f"rows_view_{DT.__name__}")
        def rows_view(arr: wp.array2d(dtype=DT), tile: wp.uint64, rows: int, base: int, n: int):
            if tile != wp.uint64(0) and n <= rows:
                cols = arr.shape[1]
                start = tile - wp.uint64(base) * wp.uint64(cols * wp.static(SIZE))  # row `base` at the tile's start
                return wp.array(ptr=start, shape=(base + rows, cols), dtype=DT)
            return arr
    elif ndim == 3:
        @wp.func(name=f"rows_view3_{DT.__name__}")
        def rows_view(arr: wp.array3d(dtype=DT), tile: wp.uint64, rows: int, base: int, n: int):
            if tile != wp.uint64(0) and n <= rows:
                a1 = arr.shape[1]
                a2 = arr.shape[2]
                start = tile - wp.uint64(base) * wp.uint64(a1 * a2 * wp.static(SIZE))
                return wp.array(ptr=start, shape=(base + rows, a1, a2), dtype=DT)
            return arr
    else:
        raise ValueError(f"ndim must be 2 or 3, got {ndim}")

    fn = _FUNCS[key] = rows_view
    return fn


def _tile_bytes(n: int) -> int:
    """Bytes a shared tile of ``n`` bytes takes (Warp aligns every tile to 16 bytes)."""
    return (int(n) + 15) // 16 * 16


def history_bytes(seeds: int, history: int, dof: int) -> int:
    """Bytes of shared memory the L-BFGS histories of ``seeds`` seeds take: ``history`` pairs of ``dof`` floats a
    seed (``s``, ``y``) and their ``rho`` and ``alpha``, a tile each."""
    f = 4
    return 2 * _tile_bytes(seeds * history * dof * f) + 2 * _tile_bytes(seeds * history * f)


def row_bytes(rows: int, bodies: int, spheres: int) -> int:
    """Bytes of shared memory ``rows`` rows of the cost take: a transform a body (``X``), a centre a sphere and a body
    bound (``C``), and a force and a moment a body (``F``, ``M``), a tile each."""
    f = 4
    return (_tile_bytes(rows * bodies * 7 * f) + _tile_bytes(rows * (spheres + bodies) * 3 * f)
            + 2 * _tile_bytes(rows * bodies * 3 * f))
