"""What Inspect shows: traces of several methods from one x_T, the per-step chunk views (DCT, Haar, metrics) and the tab's plots."""
