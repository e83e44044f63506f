"""Notifications a tab shows: errors a user can cause say what to do; unexpected ones say where to look."""

from __future__ import annotations

import logging

import viser

from backend.api import RepSAMError

__all__ = ["notify_error", "notify_info", "describe_error"]

log = logging.getLogger("repsam_ui")


def describe_error(exc: BaseException) -> tuple[str, str]:
    """(title, body) for an exception: the project's errors carry their own advice."""
    if isinstance(exc, RepSAMError):
        title = {
            "PathOutsideRootError": "Path outside the data root",
            "DatasetError": "Cannot open the dataset",
            "CorruptFrameError": "Cannot read the frame",
            "PromptError": "Bad prompt",
            "ModelError": "Model problem",
            "CheckpointError": "Checkpoint problem",
            "ConfigError": "Bad setting",
            "JobError": "Job problem",
            "SessionError": "Session problem",
            "MissingReportError": "Analysis needed first",
        }.get(type(exc).__name__, "Error")
        return title, str(exc)
    if isinstance(exc, ValueError):  # config validation (dataclass __post_init__) names the field
        return "Bad setting", str(exc)
    return "Unexpected error", f"{type(exc).__name__}: {exc}. The studio's terminal has the traceback."


def notify_error(client: viser.ClientHandle, exc: BaseException, *, context: str = "") -> None:
    """Show `exc` to one client (red, stays 12 s); log unexpected ones with their traceback."""
    title, body = describe_error(exc)
    if not isinstance(exc, (RepSAMError, ValueError)):
        log.error("%s failed", context or "studio callback", exc_info=exc)
    if context:
        title = f"{title} ({context})"
    if client is None:
        log.warning("%s: %s", title, body)
        return
    try:
        client.add_notification(title, body, auto_close_seconds=12.0, color="red")
    except Exception:  # noqa: BLE001 - the client may have disconnected meanwhile
        log.warning("could not notify client: %s: %s", title, body)


def notify_info(client: viser.ClientHandle, title: str, body: str, *, color: str = "blue",
                seconds: float = 5.0) -> None:
    """Show a short-lived informational notification to one client."""
    if client is None:
        return
    try:
        client.add_notification(title, body, auto_close_seconds=seconds, color=color)
    except Exception:  # noqa: BLE001
        log.warning("could not notify client: %s: %s", title, body)
