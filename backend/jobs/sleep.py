"""The `sleep` diagnostic job kind: sleeps in steps with progress, a metric and a resumable checkpoint.

Use it to check that a worker or a Ray cluster runs jobs (`python -m backend.jobs submit sleep --config
'{"seconds": 5, "steps": 10}'`), and in tests and benchmarks. Each step writes `state.json` (steps done)
into `ctx.checkpoint_dir`; a retried attempt resumes after the last completed step. Every run appends one
line to `checkpoint_dir/runs.log`, so a benchmark can prove that no job ran twice; the result is also
written to `run_dir/sleep_result.json` and recorded as the job's artifact.

Diagnostic options, for testing the failure paths only: `fail_at_step` raises an exception at that step
(the job fails with the traceback in its log); `crash_at_step` kills the job's process at that step the
hard way, as `crash` says: "segfault" (SIGSEGV by reading address 0), "kill" (SIGKILL, like the OOM
killer) or "exit" (os._exit(3) without cleanup). `crash_on_attempts` limits crashing to those attempts.
"""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from backend.config_json import JsonConfig, require, require_int, require_number

__all__ = ["SleepConfig", "run_sleep", "CRASH_MODES"]

CRASH_MODES = ("segfault", "kill", "exit")


@dataclass(frozen=True)
class SleepConfig(JsonConfig):
    """Config of the `sleep` diagnostic kind."""

    seconds: float = 1.0  # Total time slept over all steps (s).
    steps: int = 10  # Number of equal steps; progress, checkpoint and the "loss" metric are written per step.
    fail_at_step: int | None = None  # Diagnostic: raise RuntimeError when this step (0-based) starts.
    crash_at_step: int | None = None  # Diagnostic: kill the process when this step (0-based) starts.
    crash: str = "segfault"  # How crash_at_step kills: one of CRASH_MODES.
    crash_on_attempts: list[int] = field(default_factory=list)  # Diagnostic: crash only on these attempts ([] = all).

    def __post_init__(self) -> None:
        c = "SleepConfig"
        require_number(self.seconds, c, "seconds", lo=0, hi=10**7)
        require_int(self.steps, c, "steps", lo=1, hi=10**7)
        for name in ("fail_at_step", "crash_at_step"):
            require_int(getattr(self, name), c, name, lo=0, hi=10**7, none_ok=True)
        require(self.crash in CRASH_MODES, c, "crash", f"must be one of {list(CRASH_MODES)}, got {self.crash!r}")
        require(isinstance(self.crash_on_attempts, list) and all(
            isinstance(a, int) and not isinstance(a, bool) and a >= 1 for a in self.crash_on_attempts), c,
            "crash_on_attempts", f"must be a list of integers >= 1 ([] = every attempt), got "
                                 f"{self.crash_on_attempts!r}")


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _crash(mode: str) -> None:
    if mode == "segfault":
        import ctypes

        ctypes.string_at(0)  # reads address 0: SIGSEGV
    elif mode == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    os._exit(3)


def run_sleep(config: SleepConfig, ctx: Any) -> dict[str, Any]:
    """Sleep `config.seconds` in `config.steps` steps, resuming after the last checkpointed step.

    Returns:
        {"steps", "resumed_from" (steps already done at start), "steps_run" (this attempt), "runs"
        (executions of this job so far, this one included), "attempt"}.
    """
    state_path = ctx.checkpoint_dir / "state.json"
    start = 0
    if state_path.exists():
        start = min(int(json.loads(state_path.read_text(encoding="utf-8"))["done"]), config.steps)
        ctx.log(f"resuming after step {start} of {config.steps} (attempt {ctx.attempt})")
    with open(ctx.checkpoint_dir / "runs.log", "a", encoding="utf-8") as fh:
        fh.write(f"attempt={ctx.attempt} pid={os.getpid()} start={start}\n")
    runs = len((ctx.checkpoint_dir / "runs.log").read_text(encoding="utf-8").splitlines())

    per_step = config.seconds / config.steps
    crash_now = not config.crash_on_attempts or ctx.attempt in config.crash_on_attempts
    ctx.progress(start / config.steps, step=start, message=f"step {start}/{config.steps}")
    for step in range(start, config.steps):
        if config.fail_at_step == step:
            raise RuntimeError(f"sleep job asked to fail at step {step} (fail_at_step)")
        if config.crash_at_step == step and crash_now:
            print(f"crashing at step {step} with {config.crash} (crash_at_step)", flush=True)
            _crash(config.crash)
        deadline = time.monotonic() + per_step
        while (left := deadline - time.monotonic()) > 0:
            time.sleep(min(left, 0.05))
            ctx.raise_if_cancelled()
        _write_json_atomic(state_path, {"done": step + 1})
        ctx.metric("loss", 1.0 / (step + 2), step=step + 1)
        ctx.progress((step + 1) / config.steps, step=step + 1, message=f"step {step + 1}/{config.steps}")
    result = {"steps": config.steps, "resumed_from": start, "steps_run": config.steps - start, "runs": runs,
              "attempt": ctx.attempt}
    _write_json_atomic(ctx.run_dir / "sleep_result.json", result)
    ctx.add_artifact(ctx.run_dir / "sleep_result.json")
    return result
