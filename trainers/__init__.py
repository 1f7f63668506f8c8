"""trainers package of FGO Studio (see docs/design.md): everything that runs a policy over time.

- ``train_config`` / ``train``: the training loop (AdamW, cosine warm-up, EMA, validation,
  atomic checkpoints, resumable data order, cancel → checkpoint → exit), DDP under torchrun
  (``distributed``, ``data_order``).
- ``run_folder``: run-folder paths, the ``events.jsonl`` writer and the tailing ``EventReader``.
- ``jobs`` / ``worker`` / ``cancel``: background jobs as separate processes, found again from
  their folders.
- ``evaluate`` / ``baselines``: seeded simulator rollouts with success, ATV, JerkRMS and latency;
  post-hoc low-pass and temporal ensembling around any policy.
- ``commands``, ``bench``, ``experiment``: the CLI (``fgo-studio train|eval|jobs|bench train|experiment smoothness``).
- ``synthetic``: tiny synthetic datasets for tests and benchmarks.

Imports point one way: this package imports ``fgo_studio``, never the reverse.
"""
