"""What the fused solve (``kernels/solve.py``) reads and writes, as Warp structs: its options, the per-seed state, a
block's scratch rows, the problems, the time network's tables; the closed sets of its time terms and line searches;
the slots of its profiling build's stage clock. The host side (``warp_etaik._src.ik.fused``) fills them.
"""

import warp as wp

TIME_NONE = 0
TIME_DISTANCE = 1
TIME_CLOSED_FORM = 2
TIME_MLP = 3

STAGE_SEED = 1  # seeding and MPPI
STAGE_LBFGS = 2  # the L-BFGS stage
STAGE_POLISH = 4  # its polish
STAGE_FINAL = 8  # the final evaluation
STAGES_ALL = 15

SEARCH_EXACT = 0
SEARCH_VALUES = 1
SEARCH_LINEAR = 2


@wp.struct
class SolveParams:
    """Sizes and options of a solve (host: ``FusedSolve``).

    Attributes:
        seeds: S, rows a problem. rows: R = P S. group: G, seeds a work item. items: ceil(R / G).
        blocks: blocks launched. scratch_rows: E, scratch rows a block.
        trials: K line-search scales. particles: N MPPI particles a seed. mppi_iters, mppi_key (the noise key of
            iteration 0; iteration i uses key + i), mppi_temperature, mppi_sigma_min, mppi_sigma_max.
        lbfgs_iters, line_search (SEARCH_*), c1 (Armijo), max_step [rad], use_jac (Gauss-Newton initial matrix),
            arm_split (its blocks in absolute mode), early_exit (< 0: off; else the relative decrease below which a
            seed stops after a window), early_exit_every (iterations a window).
        polish_iters, polish_damping_start, polish_damping, polish_damping_factor, polish_max_step.
        stages: which stages run (a sum of ``STAGE_*``): seeding and MPPI, the L-BFGS stage (``lbfgs_iters``), its
            polish, the final evaluation; the refinement of rows gathered into ``st.q`` runs none of the first three,
            the rows before the pruning none but the first two. refine_iters: L-BFGS iterations of the refinement
            after the polish (0: none; a fixed count, then a second polish), w_dist_refine: the tie-breaker's weight
            there, w_dist_final: in the final evaluation.
        include_start: seed 0 of every problem is its start. local_end: seeds include_start .. local_end - 1 start
            near it (``kernels.seeds``).
        time_kind (TIME_*), w_time, w_dist (the distance tie-breaker's weight), temperature [s] and eps [rad] of the
            smoothed closed form.
        mlp_base: the time network predicts the residual over the smoothed closed form (with the model's limits).
    """

    seeds: int
    rows: int
    group: int
    items: int
    blocks: int
    scratch_rows: int
    trials: int
    particles: int
    mppi_iters: int
    mppi_key: int
    mppi_temperature: float
    mppi_sigma_min: float
    mppi_sigma_max: float
    lbfgs_iters: int
    line_search: int
    c1: float
    max_step: float
    use_jac: int
    arm_split: int
    early_exit: float
    early_exit_every: int
    polish_iters: int
    polish_damping_start: float
    polish_damping: float
    polish_damping_factor: float
    polish_max_step: float
    stages: int
    refine_iters: int
    w_dist_refine: float
    w_dist_final: float
    include_start: int
    local_end: int
    time_kind: int
    w_time: float
    w_dist: float
    temperature: float
    eps: float
    mlp_base: int


@wp.struct
class SeedState:
    """Per-seed arrays (R rows; float32 unless said): the point ``q`` (R, dof), ``cost`` (R,), ``grad`` (R, dof), the
    Gauss-Newton factor ``jac`` (R, 6, dof), the history ``s_hist``, ``y_hist`` (R, m, dof), ``rho``, ``alpha`` (R, m),
    ``count``, ``head`` (R,) int32, the direction ``d`` (R, dof), the time term at the point ``tv`` (R,), ``tg``
    (R, dof); the point before the iteration ``prev_q``, ``prev_grad``, ``prev_cost``, ``prev_tv``, ``prev_tg``
    (non-exact line searches); MPPI ``mean``, ``sigma``, ``best_q``, ``best_cost`` (R, dof), ``particles`` (R N, dof),
    ``cost_p`` (R N,); early exit ``snapshot`` (R,), ``active`` (R,) int32; the final evaluation ``pos_err``,
    ``rot_err``, ``min_dist``, ``time_value`` (R,), ``terms`` (R, 4); ``iterations`` (1,) int32: the most L-BFGS
    iterations a work item ran."""

    q: wp.array2d(dtype=wp.float32)
    cost: wp.array(dtype=wp.float32)
    grad: wp.array2d(dtype=wp.float32)
    jac: wp.array3d(dtype=wp.float32)
    s_hist: wp.array3d(dtype=wp.float32)
    y_hist: wp.array3d(dtype=wp.float32)
    rho: wp.array2d(dtype=wp.float32)
    alpha: wp.array2d(dtype=wp.float32)
    count: wp.array(dtype=wp.int32)
    head: wp.array(dtype=wp.int32)
    d: wp.array2d(dtype=wp.float32)
    tv: wp.array(dtype=wp.float32)
    tg: wp.array2d(dtype=wp.float32)
    prev_q: wp.array2d(dtype=wp.float32)
    prev_grad: wp.array2d(dtype=wp.float32)
    prev_cost: wp.array(dtype=wp.float32)
    prev_tv: wp.array(dtype=wp.float32)
    prev_tg: wp.array2d(dtype=wp.float32)
    mean: wp.array2d(dtype=wp.float32)
    sigma: wp.array2d(dtype=wp.float32)
    best_q: wp.array2d(dtype=wp.float32)
    best_cost: wp.array2d(dtype=wp.float32)
    particles: wp.array2d(dtype=wp.float32)
    cost_p: wp.array(dtype=wp.float32)
    snapshot: wp.array(dtype=wp.float32)
    active: wp.array(dtype=wp.int32)
    pos_err: wp.array(dtype=wp.float32)
    rot_err: wp.array(dtype=wp.float32)
    min_dist: wp.array(dtype=wp.float32)
    time_value: wp.array(dtype=wp.float32)
    terms: wp.array2d(dtype=wp.float32)
    iterations: wp.array(dtype=wp.int32)


@wp.struct
class Scratch:
    """Rows staged for evaluation, E a block (block b owns rows ``b E .. b E + E - 1``; float32 unless said): ``q``
    (B E, dof), ``prob`` (B E,) int32 (each row's problem), ``X`` (B E, L) transforms, ``C`` (B E, S + L) sphere and
    body-bound centres, ``F``, ``M`` (B E, L) force and moment sums, ``cost``, ``grad``, ``jac``, ``terms``,
    ``pos_err``, ``rot_err``, ``min_dist`` (as :class:`kernels.cost.EvalBuffers`), the time term ``tv``, ``tg`` and
    its scratch ``tw`` (B E, 2, dof), ``tr`` (B E, 5) (:func:`kernels.time_lanes.smooth_time_lanes`), the
    network's features ``x`` (B E, KIN), output ``y`` and input gradient ``dx`` (B E, KIN), ``flag`` (B,) int32
    (a block's count of seeds still running, for the early exit), and ``prof`` (:data:`PROFILE_SLOTS`,) float64, the
    stage clock of profiling builds (block 0's cycles a stage; unused otherwise)."""

    q: wp.array2d(dtype=wp.float32)
    prob: wp.array(dtype=wp.int32)
    X: wp.array2d(dtype=wp.transform)
    C: wp.array2d(dtype=wp.vec3)
    F: wp.array2d(dtype=wp.vec3)
    M: wp.array2d(dtype=wp.vec3)
    cost: wp.array(dtype=wp.float32)
    grad: wp.array2d(dtype=wp.float32)
    jac: wp.array3d(dtype=wp.float32)
    terms: wp.array2d(dtype=wp.float32)
    pos_err: wp.array(dtype=wp.float32)
    rot_err: wp.array(dtype=wp.float32)
    min_dist: wp.array(dtype=wp.float32)
    tv: wp.array(dtype=wp.float32)
    tg: wp.array2d(dtype=wp.float32)
    tw: wp.array3d(dtype=wp.float32)
    tr: wp.array2d(dtype=wp.float32)
    x: wp.array2d(dtype=wp.float32)
    y: wp.array(dtype=wp.float32)
    dx: wp.array2d(dtype=wp.float32)
    flag: wp.array(dtype=wp.int32)
    prof: wp.array(dtype=wp.float64)


#: The stage clock's slots (``Scratch.prof`` of a profiling build, PROFILE_SLOTS a block): a block's cycles in each
#: stage, summed over the stage's occurrences; ``evaluations`` and ``rows`` count its cost evaluations and their
#: rows, ``iterations`` its L-BFGS iterations, ``kernel`` its cycles, ``kernel_ns`` its duration in nanoseconds (the
#: global timer).
PROFILE_STAGES = ("fk", "spread", "collision", "subtree", "features", "mlp", "mlp_output", "mlp_base", "time_row",
                  "add_time", "evaluations", "rows", "step", "lbfgs_other", "mppi_sample", "mppi_cost", "mppi_update",
                  "seeding", "polish", "final", "kernel", "kernel_ns", "iterations", "mppi", "lbfgs", "refine")
PROFILE_SLOTS = 32
_P = {name: i for i, name in enumerate(PROFILE_STAGES)}


@wp.struct
class Problems:
    """What the solve is asked (read-only): ``target`` (P, 2) transforms, ``q_start`` (P, dof), the seed table
    ``seeds`` (S, dof), the joint limits ``lower``, ``upper``, ``vlim`` [rad/s], ``alim`` [rad/s^2] (dof,), the initial
    MPPI spread ``sigma0`` (dof,) [rad], the line-search ``scales`` (K,) and the polish metric ``metric`` (dof,)."""

    target: wp.array2d(dtype=wp.transform)
    q_start: wp.array2d(dtype=wp.float32)
    seeds: wp.array2d(dtype=wp.float32)
    lower: wp.array(dtype=wp.float32)
    upper: wp.array(dtype=wp.float32)
    vlim: wp.array(dtype=wp.float32)
    alim: wp.array(dtype=wp.float32)
    sigma0: wp.array(dtype=wp.float32)
    scales: wp.array(dtype=wp.float32)
    metric: wp.array(dtype=wp.float32)


_MLP_STRUCTS: dict = {}


def mlp_struct(dtype):
    """The ``wp.struct`` of the time network's tables with weights of ``dtype`` (one per dtype)."""
    key = str(dtype)
    s = _MLP_STRUCTS.get(key)
    if s is not None:
        return s
    WT = dtype

    @wp.struct
    class Mlp:
        """The time network (``kernels.mlp_block`` layouts) and its feature and output scaling: ``lo``, ``inv_span``
        (6 dof,), ``t_lo``, ``t_span`` [s]; the closed-form base's limits ``vmax``, ``amax`` (dof,); ``save`` (B depth
        M, W) the backward pass's scratch."""

        wf0: wp.array2d(dtype=WT)
        wfh: wp.array2d(dtype=WT)
        wbh: wp.array2d(dtype=WT)
        w0: wp.array2d(dtype=WT)
        bias: wp.array2d(dtype=wp.float32)
        w_out: wp.array2d(dtype=wp.float32)
        b_out: float
        n_res: int
        lo: wp.array(dtype=wp.float32)
        inv_span: wp.array(dtype=wp.float32)
        t_lo: float
        t_span: float
        vmax: wp.array(dtype=wp.float32)
        amax: wp.array(dtype=wp.float32)
        save: wp.array2d(dtype=WT)

    _MLP_STRUCTS[key] = Mlp
    return Mlp
