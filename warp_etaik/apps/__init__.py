"""The applications: the ``warp-etaik`` commands (``cli``) and what they run: the scan (``scan``, ``viewpoints``,
``plots``), data sets (``dataset``, ``dataset_files``, ``pair_sampling``, ``label_checks``, ``dataset_cli``),
training and its metrics (``train``, ``time_metrics``, ``train_cli``), the paper's evaluation (``evaluate``,
``experiments``, ``results``) and the ``newton.ik`` baseline (``baselines``). They import only the public face:
``warp_etaik``, its facades and the device code of ``warp_etaik.kernels``."""
