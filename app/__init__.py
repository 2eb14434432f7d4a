"""groundrisk: per-pixel ground-risk maps from nadir aerial imagery (SDD classes -> SORA-style risk levels)."""

__version__ = "0.1.0"
