"""Loader for the graspnet layout (being written)."""
