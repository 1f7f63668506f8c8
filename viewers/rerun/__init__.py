"""Headless Rerun logging: traces, datasets and evaluations to .rrd files, and the `log` commands."""
