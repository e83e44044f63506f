"""Loader for the ycbv layout (being written)."""
