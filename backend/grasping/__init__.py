"""Grasping evaluation: does better segmentation give better grasps?

Perception is the only variable: per trial the simulator (pybullet, DIRECT) holds the scene, the project's own
renderer draws the RGB-D view from the simulator's poses (same sensor and transparency model as the synthetic
domains), each model segments the same prompt, one planner turns the masked point cloud into a grasp, one robot
executes it. Reference rows `oracle` (ground-truth mask) and `box-only` bound the effect.

    from backend.grasping import evaluate_grasping
    report = evaluate_grasping(["oracle", "box-only", "sam-tiny"], "transparent", seeds=[42, 123], trials=25)
    print(report.markdown())

Command line: `python -m backend.grasping --models oracle,box-only,sam-tiny --scenario transparent`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Callable

from backend.grasping.config import REFERENCE_MODELS, SCENARIOS, GraspEvalConfig, TrialConfig

if TYPE_CHECKING:
    from backend.grasping.report import GraspReport

__all__ = ["evaluate_grasping", "GraspEvalConfig", "TrialConfig", "SCENARIOS", "REFERENCE_MODELS"]


def evaluate_grasping(models: Sequence[str], scenario: str, *, seeds: Sequence[int] = (42, 123, 456, 789, 1024),
                      trials: int = 25, workers: int = 1, out: str | os.PathLike[str] = "bench/results/grasping",
                      trial_config: TrialConfig | dict[str, Any] | None = None,
                      progress: Callable[[int, int, str], None] | None = None,
                      show_bar: bool = False) -> "GraspReport":
    """Evaluate segmentation models by grasping in simulation (resumes from `out`'s trials.jsonl).

    Args:
        models: table rows: `oracle`, `box-only`, model names (`sam-tiny`) or checkpoint / run paths; the first
            non-reference one is the zero-shot baseline the others are t-tested against.
        scenario: one of `SCENARIOS` (standard, transparent, clutter, bin).
        seeds: scene seeds (mean +- std over them); trials: trials per seed.
        workers: parallel worker processes.
        out: results folder (`trials.jsonl`, `grasping.json`, `grasping.md`).
        trial_config: simulation / robot / planner settings (default `TrialConfig()`: Panda, 640x480).
        progress: called as progress(done, total, message) after each trial.

    Raises:
        ConfigError: a bad scenario, seed list, trial count or setting. ModelError / CheckpointError: a model
        cannot be loaded.
    """
    from backend.grasping.runner import run_evaluation

    cfg = GraspEvalConfig(models=tuple(models), scenario=scenario, seeds=tuple(seeds), trials=trials,
                          out=str(out), workers=workers,
                          trial=trial_config if trial_config is not None else TrialConfig())
    return run_evaluation(cfg, progress=progress, show_bar=show_bar)
