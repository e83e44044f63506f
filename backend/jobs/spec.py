"""The job queue's value types: what a job asks for (`JobSpec`) and where it stands (`JobStatus`).

Both are frozen dataclasses with a JSON round-trip (`to_dict` / `from_dict`, `to_json` / `from_json`).
Times are UNIX seconds (float, UTC); `progress` is a fraction in [0, 1].
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

__all__ = ["JobState", "Resources", "JobSpec", "JobStatus", "TERMINAL_STATES", "Claim", "MetricPoint", "WorkerInfo"]


class JobState(str, enum.Enum):
    """Lifecycle of a job: queued -> running -> succeeded | failed | cancelled (running -> queued on retry)."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def terminal(self) -> bool:
        """True for the states a job never leaves."""
        return self in TERMINAL_STATES


TERMINAL_STATES = frozenset({JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED})


def _from_known_fields(cls: type, data: dict[str, Any], what: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ValueError(f"{what}: expected a JSON object, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{what}: unknown field(s) {unknown}; known fields are {sorted(known)}")
    return dict(data)


@dataclass(frozen=True)
class Resources:
    """What one run of a job needs; the Ray executor schedules on it, the local executor only records it."""

    num_cpus: float = 1.0  # CPU cores the job's task reserves (Ray `num_cpus`).
    num_gpus: float = 0.0  # GPUs the job's task reserves (Ray `num_gpus`); fractions share a GPU.
    memory_gb: float | None = None  # RAM the task reserves on Ray (None: no reservation).

    def __post_init__(self) -> None:
        for name in ("num_cpus", "num_gpus"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
                raise ValueError(f"resources.{name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.memory_gb is not None and (
            not isinstance(self.memory_gb, (int, float)) or isinstance(self.memory_gb, bool) or not self.memory_gb > 0
        ):
            raise ValueError(f"resources.memory_gb must be a number > 0 or null, got {self.memory_gb!r}")
        if self.memory_gb is not None:
            object.__setattr__(self, "memory_gb", float(self.memory_gb))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Resources:
        """Inverse of `to_dict`; unknown fields raise ValueError."""
        return cls(**_from_known_fields(cls, data, "resources"))


@dataclass(frozen=True)
class JobSpec:
    """A job as submitted: which kind runs, with which (validated, JSON) config, how urgently, on what."""

    kind: str  # Registered kind name (see backend.jobs.kinds), e.g. "sleep".
    config: dict[str, Any] = field(default_factory=dict)  # The kind's config as JSON (validated at submit).
    priority: int = 0  # Higher runs first; equal priorities run in submission order.
    resources: Resources = field(default_factory=Resources)  # What one run reserves (Ray executor).
    max_attempts: int = 3  # Runs allowed when a worker dies mid-job (heartbeat expiry) before it fails.

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or not self.kind:
            raise ValueError(f"kind must be a non-empty string, got {self.kind!r}")
        if not isinstance(self.config, dict):
            raise ValueError(f"config must be a JSON object (dict), got {type(self.config).__name__}")
        try:
            json.dumps(self.config, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"config must be JSON-serialisable: {exc}") from None
        if not isinstance(self.priority, int) or isinstance(self.priority, bool):
            raise ValueError(f"priority must be an integer, got {self.priority!r}")
        if isinstance(self.resources, dict):
            object.__setattr__(self, "resources", Resources.from_dict(self.resources))
        if not isinstance(self.resources, Resources):
            raise ValueError(f"resources must be a Resources, got {type(self.resources).__name__}")
        if not isinstance(self.max_attempts, int) or isinstance(self.max_attempts, bool) or self.max_attempts < 1:
            raise ValueError(f"max_attempts must be an integer >= 1, got {self.max_attempts!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "kind": self.kind,
            "config": self.config,
            "priority": self.priority,
            "resources": self.resources.to_dict(),
            "max_attempts": self.max_attempts,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> JobSpec:
        """Inverse of `to_dict`; unknown fields raise ValueError."""
        return cls(**_from_known_fields(cls, data, "job spec"))

    def to_json(self) -> str:
        """Compact JSON text."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> JobSpec:
        """Inverse of `to_json`."""
        return cls.from_dict(json.loads(text))


@dataclass(frozen=True)
class JobStatus:
    """A snapshot of one job as the store holds it (what the UI shows and `status ID --json` prints)."""

    id: int  # The job's id in its workspace's store.
    kind: str  # The job kind's name.
    state: JobState  # Where the job is in its lifecycle.
    progress: float  # Fraction done in [0, 1] of the current attempt.
    message: str  # Last progress message (or the error summary once failed).
    created: float  # Submission time (UNIX s).
    started: float | None  # Start of the current/last attempt (UNIX s), None while never run.
    finished: float | None  # Time it reached a terminal state (UNIX s).
    artifacts: tuple[str, ...] = ()  # Files it produced, relative to the workspace.
    step: int | None = None  # Last step reported with progress.
    priority: int = 0  # As submitted.
    attempts: int = 0  # Runs started so far (1 on the first run; more after a worker died).
    max_attempts: int = 3  # As submitted.
    worker: str | None = None  # Id of the worker that runs / last ran it.
    heartbeat: float | None = None  # Last sign of life of its worker (UNIX s).
    cancel_requested: bool = False  # True once cancel was asked for a running job.
    result: dict[str, Any] | None = None  # The kind's return value once succeeded.
    error: str | None = None  # One-line reason once failed (the traceback is in the log).
    config: dict[str, Any] = field(default_factory=dict)  # The validated config it runs with.
    resources: Resources = field(default_factory=Resources)  # As submitted.

    def __post_init__(self) -> None:
        if not isinstance(self.state, JobState):
            object.__setattr__(self, "state", JobState(self.state))
        if isinstance(self.resources, dict):
            object.__setattr__(self, "resources", Resources.from_dict(self.resources))
        object.__setattr__(self, "artifacts", tuple(self.artifacts))
        if not 0.0 <= float(self.progress) <= 1.0:
            raise ValueError(f"progress must be in [0, 1], got {self.progress!r}")

    @property
    def done(self) -> bool:
        """True once the job is succeeded, failed or cancelled."""
        return self.state.terminal

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (state as its string value)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["state"] = self.state.value
        out["artifacts"] = list(self.artifacts)
        out["resources"] = self.resources.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> JobStatus:
        """Inverse of `to_dict`; unknown fields raise ValueError."""
        return cls(**_from_known_fields(cls, data, "job status"))

    def to_json(self) -> str:
        """JSON text (what `python -m backend.jobs status ID --json` prints)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> JobStatus:
        """Inverse of `to_json`."""
        return cls.from_dict(json.loads(text))


@dataclass(frozen=True)
class Claim:
    """What a worker gets when it claims a job: enough to run one attempt, plus the lease that fences it."""

    job_id: int
    lease: str  # Token every write of this attempt must present.
    attempt: int  # 1 on the first run.
    kind: str
    config: dict[str, Any]
    resources: Resources


@dataclass(frozen=True)
class MetricPoint:
    """One value of a job's metric stream (e.g. the loss at one step)."""

    seq: int  # Increasing id: pass the last one seen as `after` to get only newer points.
    name: str
    step: int
    value: float
    t: float  # UNIX s.
    attempt: int


@dataclass(frozen=True)
class WorkerInfo:
    """One worker process as it registered itself."""

    id: str
    host: str
    pid: int
    executor: str  # "local" or "ray".
    concurrency: int
    started: float
    heartbeat: float
    stopped: float | None
