"""recorders package of FGO Studio (see docs/design.md)."""
