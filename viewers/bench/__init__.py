"""The studio's benches: a trace's cost on the compute worker and a whole workflow."""
