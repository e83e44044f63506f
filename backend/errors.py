"""The project's own exception types.

Every error a user can cause (bad path, corrupt file, wrong checkpoint, bad prompt, bad config) raises one of
these with a message that says what was wrong and what to do.
"""

from __future__ import annotations

__all__ = [
    "RepSAMError",
    "Cancelled",
    "DatasetError",
    "CorruptFrameError",
    "ModelError",
    "CheckpointError",
    "PromptError",
    "ConfigError",
    "JobError",
    "PathOutsideRootError",
    "MissingReportError",
    "ExportError",
]


class RepSAMError(Exception):
    """Base class of every error RepSAM Studio raises on purpose."""


class DatasetError(RepSAMError):
    """A dataset root, layout or file is missing or not what its format requires."""


class CorruptFrameError(DatasetError):
    """One frame of a dataset could not be read (missing/corrupt file, mismatched sizes)."""


class ModelError(RepSAMError):
    """A model name is unknown or a model cannot be built or used as asked."""


class CheckpointError(ModelError):
    """A checkpoint file is missing, truncated, or not the layout that was expected."""


class PromptError(RepSAMError):
    """A prompt is empty, malformed or outside the image."""


class ConfigError(RepSAMError, ValueError):
    """A configuration field has an invalid value (the message names the field)."""


class JobError(RepSAMError):
    """A job cannot be submitted, found or controlled as asked."""


class PathOutsideRootError(RepSAMError):
    """A path given by a user resolves outside the configured data or workspace roots."""


class Cancelled(Exception):
    """Raised inside a job (by `ctx.progress` / `ctx.raise_if_cancelled`) once cancel was requested.

    Not a `RepSAMError` (nothing went wrong): let it propagate, and the executor records the job as cancelled.
    Defined here, below every layer, so a job's run function (`backend.training.job`, ...) can catch it without
    importing the job queue above it.
    """


class MissingReportError(RepSAMError):
    """A step needs an analysis result (e.g. a CKA report of this model) that has not been computed yet."""


class ExportError(ModelError):
    """A model, or one part of it, cannot be exported (the message names the part and why)."""
