"""Datasets: the DP3-layout zarr store, padded windows, statistics, generation, rendering, import.

Import the submodules directly; this package imports nothing heavy on its own:
``schema`` (schema 2, ``SIM_STATE_KEY``), ``store`` (``ReplayStore``: commit record, DP3 read-only
view, ``adopt``), ``migrate`` (schema 1 → 2 in place), ``windows``, ``generate``, ``render``,
``import_robosuite`` (robosuite and robomimic hdf5), ``export_dp3`` (DP3's key names), ``sim_env``.
"""
