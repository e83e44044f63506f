"""Built-in dataset formats; importing this package registers each with `backend.data.dataset`."""

from backend.data.formats import bop, cleargrasp, graspnet, ocid, repsam, wisdom, ycbv  # noqa: F401
