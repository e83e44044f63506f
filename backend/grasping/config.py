"""Configs of the grasping evaluation: one trial's simulation/robot/planner settings and the whole run.

Light module (numpy-free, no pybullet, no torch): the job queue imports it at submit time to validate a config.
Every config is a dataclass with defaults, validation in `__post_init__` (a `ConfigError`, which is a
`ValueError`, naming the field) and a JSON round-trip (`to_dict` / `from_dict`, `to_json` / `from_json`).
Runtime-only settings (worker count, progress callback) are arguments of the runner, never fields of
`TrialConfig`; `GraspEvalConfig` carries `workers` only because a job must say how many processes it may use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from backend.config_json import JsonConfig, require
from backend.errors import ConfigError

__all__ = ["SCENARIOS", "REFERENCE_MODELS", "ROBOTS", "TrialConfig", "GraspEvalConfig"]

SCENARIOS: tuple[str, ...] = ("standard", "transparent", "clutter", "bin")
REFERENCE_MODELS: tuple[str, ...] = ("oracle", "box-only")  # ground-truth mask, whole prompt box
ROBOTS: tuple[str, ...] = ("panda", "floating")  # Franka Panda arm, or its hand alone moved by a constraint


def _pos(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


@dataclass(frozen=True)
class TrialConfig(JsonConfig):
    """Everything that fixes one trial apart from (scenario, seed, trial index) and the segmentation model."""

    robot: str = "panda"  # "panda" (arm + hand, IK) or "floating" (the same hand and fingers, no arm: fast)
    image_width: int = 640  # rendered RGB-D width in pixels (the domains render 640x480)
    image_height: int = 480  # rendered RGB-D height in pixels
    sensor_noise: bool = True  # the scenario's sensor model (noise, dropout, transparent depth); False = ideal
    time_step: float = 1.0 / 240.0  # physics step (s)
    settle_s: float = 0.5  # simulated time for the dropped objects to come to rest before the first view (s)
    lift_height: float = 0.15  # how far the target is lifted (m)
    hold_s: float = 2.0  # how long it is held at the top (s)
    success_height: float = 0.10  # the target must end at least this much above where it rested (m)
    slip_threshold: float = 0.01  # target motion relative to the fingers during lift/hold that counts as slip (m)
    max_regrasps: int = 2  # further attempts after a failed one (each re-renders and re-segments)
    max_steps: int = 6000  # hard cap on physics steps per attempt: a trial never runs unbounded
    gripper_force: float = 40.0  # closing force per finger (N); Panda's hand holds 70 N continuous in total
    finger_friction: float = 1.0  # lateral friction of the finger pads (Bullet multiplies both bodies')
    min_target_pixels: int = 150  # a target must show at least this many pixels (at 640x480, scaled with size)
    min_visible_fraction: float = 0.35  # and at least this fraction of its unoccluded silhouette
    planner_candidates: int = 400  # antipodal grasp candidates sampled per plan

    def __post_init__(self) -> None:
        c = "TrialConfig"
        require(self.robot in ROBOTS, c, "robot", f"must be one of {ROBOTS}, got {self.robot!r}")
        for name in ("image_width", "image_height", "max_steps", "min_target_pixels", "planner_candidates"):
            v = getattr(self, name)
            require(isinstance(v, int) and not isinstance(v, bool) and v > 0, c, name,
                     f"must be a positive integer, got {v!r}")
        require(16 <= self.image_width <= 4096 and 16 <= self.image_height <= 4096, c, "image_width",
                 "and image_height must be between 16 and 4096 pixels")
        require(isinstance(self.sensor_noise, bool), c, "sensor_noise", f"must be true or false, got {self.sensor_noise!r}")
        require(_pos(self.time_step) and self.time_step <= 0.02, c, "time_step",
                 f"must be in (0, 0.02] seconds, got {self.time_step!r}")
        for name in ("settle_s", "lift_height", "hold_s", "success_height", "slip_threshold", "gripper_force",
                     "finger_friction"):
            require(_pos(getattr(self, name)), c, name, f"must be a positive number, got {getattr(self, name)!r}")
        require(self.success_height < self.lift_height, c, "success_height",
                 f"must be below lift_height ({self.lift_height}), got {self.success_height!r}")
        require(isinstance(self.max_regrasps, int) and not isinstance(self.max_regrasps, bool)
                 and 0 <= self.max_regrasps <= 10, c, "max_regrasps",
                 f"must be an integer in [0, 10], got {self.max_regrasps!r}")
        require(isinstance(self.min_visible_fraction, (int, float)) and 0.0 <= self.min_visible_fraction <= 1.0,
                 c, "min_visible_fraction", f"must be in [0, 1], got {self.min_visible_fraction!r}")

    @property
    def steps_per_second(self) -> int:
        return int(round(1.0 / self.time_step))


def _split_names(v: Any) -> tuple[str, ...]:
    if isinstance(v, str):
        v = [s for s in v.split(",")]
    return tuple(str(s).strip() for s in v if str(s).strip())


@dataclass(frozen=True)
class GraspEvalConfig(JsonConfig):
    """One grasping evaluation: which models, which scenario, how many seeds and trials, where results go.

    Models are names (`oracle`, `box-only`, `sam-tiny`, a registered SAM size) or paths (a checkpoint file or
    a fine-tuning run directory). The first model that is not a reference row is the zero-shot baseline the
    others are tested against.
    """

    models: tuple[str, ...] = ("oracle", "box-only", "sam-tiny")  # rows of the table, in order
    scenario: str = "standard"  # one of SCENARIOS
    seeds: tuple[int, ...] = (42, 123, 456, 789, 1024)  # scene seeds; mean +- std is taken over them
    trials: int = 25  # trials per seed (trial index 0..trials-1 picks scene, camera and target)
    out: str = "bench/results/grasping"  # results folder (trials.jsonl, grasping.json, grasping.md)
    workers: int = 1  # worker processes (runtime only: results do not depend on it)
    trial: TrialConfig = field(default_factory=TrialConfig)  # simulation / robot / planner settings

    _tuples = ("models", "seeds")
    _nested = {"trial": TrialConfig}

    def __post_init__(self) -> None:
        c = "GraspEvalConfig"
        models = _split_names(self.models)
        require(len(models) > 0, c, "models", "must name at least one model (e.g. oracle,box-only,sam-tiny)")
        require(len(set(models)) == len(models), c, "models", f"lists a model twice: {list(models)}")
        object.__setattr__(self, "models", models)
        require(self.scenario in SCENARIOS, c, "scenario", f"must be one of {SCENARIOS}, got {self.scenario!r}")
        seeds = self.seeds
        if isinstance(seeds, str):
            seeds = _split_names(seeds)
        try:
            seeds = tuple(int(s) for s in seeds)
        except (TypeError, ValueError):
            raise ConfigError(f"{c}.seeds must be integers, got {self.seeds!r}") from None
        require(len(seeds) > 0 and len(set(seeds)) == len(seeds) and all(s >= 0 for s in seeds), c, "seeds",
                 f"must be distinct non-negative integers, got {self.seeds!r}")
        object.__setattr__(self, "seeds", seeds)
        require(isinstance(self.trials, int) and not isinstance(self.trials, bool) and 1 <= self.trials <= 10000,
                 c, "trials", f"must be an integer in [1, 10000], got {self.trials!r}")
        require(isinstance(self.workers, int) and not isinstance(self.workers, bool) and 1 <= self.workers <= 64,
                 c, "workers", f"must be an integer in [1, 64], got {self.workers!r}")
        require(isinstance(self.out, str) and self.out.strip() != "", c, "out", "must be a folder path")
        if isinstance(self.trial, dict):
            object.__setattr__(self, "trial", TrialConfig.from_dict(self.trial))
        require(isinstance(self.trial, TrialConfig), c, "trial", "must be a TrialConfig (or its JSON object)")

    @property
    def baseline(self) -> str | None:
        """The zero-shot row the others are compared with: the first model that is not a reference row."""
        return next((m for m in self.models if m not in REFERENCE_MODELS), None)
