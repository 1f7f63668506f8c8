"""Datasets: the DP3-layout zarr store, padded windows, statistics, generation, rendering, import.

Import the submodules directly (``fgo_studio.data.store``, ``fgo_studio.data.windows``); this
package imports nothing heavy on its own.
"""
