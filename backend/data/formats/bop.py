"""Loader for the bop layout (being written)."""
