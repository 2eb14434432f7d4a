"""Offline training, export and retraining (needs the ``[train]`` extra: torch, transformers)."""
