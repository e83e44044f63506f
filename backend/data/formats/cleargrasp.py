"""Loader for the cleargrasp layout (being written)."""
