"""Train a small execution-time model on TOPP-RA labels and use it as the solver's objective.

A real model takes 250,000 pairs (``warp-etaik dataset`` / ``warp-etaik train``, docs/time_model.md); this one
takes 2,000 pairs and a few epochs, so it runs in about a minute on a CPU and shows the steps.

    python examples/04_train_time_model.py [OUT_DIR]
"""

import os
import sys
import tempfile

import warp_etaik as we
from warp_etaik.apps.dataset import build_dataset
from warp_etaik.apps.dataset_files import load_dataset
from warp_etaik.apps.train import TrainConfig, signature_from_meta, train_model

out = sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp(prefix="etaik-model-")
system = we.load_system("dual_franka")
meta = build_dataset(system, os.path.join(out, "data"), pairs=2000, labels="closed_form", shard_size=1000,
                     rank_starts=20, rank_goals=4, progress=False)
q0, q1, t, meta = load_dataset(os.path.join(out, "data"))
config = TrainConfig(epochs=5, width=64, depth=2, batch_size=256, base="closed_form")
model = train_model(q0, q1, t, signature=signature_from_meta(meta), config=config, device="cpu",
                    out=os.path.join(out, "model.pt"), log=None)
print(f"trained on {len(t)} pairs: best epoch {model.training_info['best_epoch'] + 1} of {config.epochs}")

model = we.TimeModel.load(os.path.join(out, "model.pt"), system=system)
q_start = system.sample_configurations(1, seed=0)
target = system.relative_pose(system.sample_configurations(1, seed=1))
result = we.Solver(system, objective="mlp", time_model=model, num_seeds=16).solve(target, q_start)
print(f"success: {bool(result.success[0])}")
