"""torch's CPU threads for the MLP time model: the batch-size policy, --threads, and equal answers."""

import numpy as np
import pytest

from warp_etaik._src.core.threads import SMALL_BATCH_ROWS, check_threads, torch_threads, torch_threads_for
from warp_etaik.apps.cli import main


def test_small_batches_run_on_one_thread():
    import torch

    default = torch.get_num_threads()
    assert torch_threads_for(1) == 1 and torch_threads_for(SMALL_BATCH_ROWS) == 1
    assert torch_threads_for(SMALL_BATCH_ROWS + 1) == default


def test_torch_threads_sets_and_restores():
    import torch

    before = torch.get_num_threads()
    with torch_threads(rows=1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with torch_threads(3):
        assert torch.get_num_threads() == 3
    assert torch.get_num_threads() == before
    with torch_threads():  # nothing asked: left as it is
        assert torch.get_num_threads() == before
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="integer >= 1"):
            check_threads(bad)


def test_thread_count_gives_equal_answers(ur5_iiwa):
    """The MLP objective's solve on one torch thread and on two returns the same configurations."""
    from warp_etaik import Solver, TimeModel

    model = TimeModel.load("ur5_iiwa-toppra", system=ur5_iiwa, device="cpu")
    solver = Solver(ur5_iiwa, objective="mlp", time_model=model, num_seeds=32, mppi_iters=2, lbfgs_iters=10,
                    device="cpu", seed=0)
    q0 = ur5_iiwa.sample_configurations(2, seed=3)
    target = ur5_iiwa.relative_pose(ur5_iiwa.sample_configurations(2, seed=4))
    with torch_threads(1):
        a = solver.solve(target, q0)
    with torch_threads(2):
        b = solver.solve(target, q0)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.terms["time"], b.terms["time"])


@pytest.mark.parametrize("command", [["scan"], ["evaluate", "--experiment", "general"]])
def test_threads_flag_is_checked_before_the_output_folder(command, tmp_path, capsys):
    out = tmp_path / "o"
    assert main([*command, "--threads", "0", "--out", str(out)]) == 2
    assert "--threads must be an integer >= 1" in capsys.readouterr().err
    assert not out.exists()
