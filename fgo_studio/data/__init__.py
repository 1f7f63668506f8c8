"""Datasets: the DP3-layout zarr store, padded windows, statistics, generation, rendering, import.

Import the submodules directly; this package imports nothing heavy on its own:
``schema`` (schema 2, ``SIM_STATE_KEY``), ``store`` (``ReplayStore``: commit record, DP3 read-only
view, ``adopt``; its layers ``store_reader``, ``store_writer``, ``store_recovery``), ``migrate``
(schema 1 → 2 in place; ``migrate_pending`` finishes one killed after its commit), ``windows``,
``generate``, ``render``, ``import_robosuite`` (robosuite and robomimic hdf5), ``export_dp3`` (DP3's
key names), ``sim_env`` (the dataset env, observing stored states, a demo's own model).

Imports among these point one way, downwards (no cycle, not even through function-level
imports): ``schema`` at the bottom; ``store_reader`` below ``store_writer`` below
``store_recovery`` below ``store``, which also imports ``migrate_pending``; ``sim_env`` beside the
store; ``migrate``, ``render``, ``import_robosuite``, ``generate``, ``windows``, ``export_dp3``
and ``commands`` above it.
"""
