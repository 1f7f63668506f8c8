"""trainers package of FGO Studio (see DESIGN.md)."""
