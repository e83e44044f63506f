"""Loader for the wisdom layout (being written)."""
