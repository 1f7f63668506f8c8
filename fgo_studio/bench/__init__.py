"""Benchmarks (scripts that print figures and one JSON line)."""
