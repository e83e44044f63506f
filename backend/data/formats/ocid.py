"""Loader for the ocid layout (being written)."""
