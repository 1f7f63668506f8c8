"""Evaluation: seeded rollouts, metrics, results files, and the post-hoc smoothers that wrap any policy."""
