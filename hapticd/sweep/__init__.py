"""Sweeps: many offline runs across parameter sets, classified stable or not (Z-width)."""
