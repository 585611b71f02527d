"""One batched L-BFGS for the package's optimisations: the IK solver (``ik/solver.py``) and the collision-free
planner (``plan/optimise.py``).

Every row is an independent problem of ``V`` variables in a box ``[lower, upper]``. One iteration of a row is a
parallel line search: the step kernel (``kernels/lbfgs.py``) accepts the lowest-cost trial that satisfies Armijo
among the ``K`` trials of the last search (or resets the row's history when none does), appends the curvature
pair, computes the next two-loop direction (step capped at ``max_step``) and writes the ``K`` new trial points
``clamp(x + scale_k * d)``. The caller evaluates the trials' costs (and, for the exact line search, their
gradients) between two step launches; every iteration is the same fixed launch sequence, with no host
synchronisation.

:class:`LbfgsState` holds what the iterations carry; :func:`step` and :func:`append_history` are the only launches
of the step and history kernels; :func:`minimize` is the loop of the exact line search.
"""

from __future__ import annotations

from collections.abc import Callable

import warp as wp

from ...kernels import lbfgs as klbfgs

__all__ = ["ARMIJO", "LbfgsState", "append_history", "minimize", "step"]

#: Sufficient-decrease constant of the line search's Armijo test.
ARMIJO = 1e-4


class LbfgsState:
    """The L-BFGS state of ``rows`` rows of ``variables`` variables (float32 Warp arrays on ``device``).

    Attributes:
        d: (rows, V) the current search direction.
        alpha: (rows, history) scratch of the two-loop recursion.
        s_hist, y_hist: (rows, history, V) the curvature pairs (step, gradient change), a ring buffer.
        rho: (rows, history) ``1 / (y . s)`` of each pair.
        count, head: (rows,) int32: pairs held and the ring buffer's next slot.
        trial_x: (rows * trials, V) the line search's trial points, ``trials`` consecutive rows per row.
    """

    def __init__(self, rows: int, variables: int, *, history: int, trials: int, device):
        def z(*shape, dtype=wp.float32):
            return wp.zeros(shape, dtype=dtype, device=device)

        self.rows, self.variables, self.history, self.trials = rows, variables, history, trials
        self.trial_x = z(rows * trials, variables)
        self.d, self.alpha = z(rows, variables), z(rows, history)
        self.s_hist, self.y_hist, self.rho = z(rows, history, variables), z(rows, history, variables), z(rows, history)
        self.count, self.head = z(rows, dtype=wp.int32), z(rows, dtype=wp.int32)

    def reset(self) -> None:
        """Forget every row's history (the next direction is steepest descent, or the initial matrix's)."""
        self.count.zero_()
        self.head.zero_()


def step(
    state: LbfgsState,
    x,
    cost,
    grad,
    jac,
    trial_cost,
    trial_grad,
    trial_jac,
    scales,
    lower,
    upper,
    *,
    max_step: float,
    accept: bool,
    exact: bool,
    direction: bool,
    arm_split: int = 0,
    threads: int = 1,
    device=None,
) -> None:
    """One launch of the step kernel over all rows.

    Args:
        state: The rows' L-BFGS state (history, direction, trial points).
        x, cost, grad: (R, V), (R,), (R, V) the rows' current points, costs and gradients; with ``accept`` the
            accepted trial's replace them.
        jac: (R, GN_ROWS, V) the Gauss-Newton factor at the current points, or a (0, GN_ROWS, V) array for plain
            L-BFGS (the initial inverse Hessian ``gamma I``).
        trial_cost, trial_grad, trial_jac: the last line search's trial costs (R * K,), gradients (R * K, V) and
            Gauss-Newton factors (R * K, GN_ROWS, V), read by ``accept``.
        scales: (K,) the line search's step scales; lower, upper: (V,) the box.
        max_step: Cap of a direction's largest variable change [the variables' unit].
        accept: Accept the best trial of the last line search (not on the first launch).
        exact: The trials' gradients are exact (the acceptance builds the curvature pair from them); otherwise
            the caller appends the pair with :func:`append_history` after evaluating the accepted points.
        direction: Compute the next direction and its trial points.
        arm_split: First variable of the second Gauss-Newton block (0: one block).
        threads: Threads a row: 1 (``lbfgs_step_kernel``) or a block (``lbfgs_step_block_kernel``, at most
            ``kernels.lbfgs.LANES`` variables; ``kernels.policy.step_threads`` chooses).
    """
    args = dict(
        inputs=[
            trial_cost,
            trial_grad,
            scales,
            lower,
            upper,
            ARMIJO,
            max_step,
            int(accept),
            int(exact),
            int(direction),
            trial_jac,
            arm_split,
        ],
        outputs=[
            x,
            cost,
            grad,
            jac,
            state.s_hist,
            state.y_hist,
            state.rho,
            state.count,
            state.head,
            state.alpha,
            state.d,
            state.trial_x,
        ],
        device=device,
    )
    if threads > 1 and state.variables <= klbfgs.LANES:
        wp.launch_tiled(klbfgs.lbfgs_step_block_kernel, dim=[state.rows], block_dim=threads, **args)
    else:
        wp.launch(klbfgs.lbfgs_step_kernel, dim=state.rows, **args)


def append_history(state: LbfgsState, x_prev, grad_prev, x, grad, *, device=None) -> None:
    """Append every row's curvature pair ``(x - x_prev, grad - grad_prev)`` from exact gradients (line searches
    whose trials carry values only)."""
    wp.launch(
        klbfgs.history_kernel,
        dim=state.rows,
        inputs=[x_prev, grad_prev, x, grad],
        outputs=[state.s_hist, state.y_hist, state.rho, state.count, state.head],
        device=device,
    )


def minimize(
    state: LbfgsState,
    iterations: int,
    launch_step: Callable[..., None],
    evaluate_trials: Callable[[], None],
    *,
    last_direction: bool = True,
) -> None:
    """``iterations`` iterations of the exact line search.

    ``launch_step(accept=..., direction=...)`` launches :func:`step` with the caller's arrays;
    ``evaluate_trials()`` evaluates the cost and gradient at ``state.trial_x``. The first launch computes the
    first direction from the current points, each iteration evaluates the trials and accepts one;
    ``last_direction=False`` leaves the last acceptance without a new direction (nothing reads it).
    """
    launch_step(accept=False, direction=last_direction or iterations > 0)
    for it in range(iterations):
        evaluate_trials()
        launch_step(accept=True, direction=last_direction or it < iterations - 1)
