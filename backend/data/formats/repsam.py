"""Loader for the repsam layout (being written)."""
