"""Experiments: the smoothness comparison, its figures, the chunk spectra and the results tables."""
