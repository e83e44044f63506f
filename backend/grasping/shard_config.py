"""Config of the `grasp_shard` job kind: one (scenario, model, seed) shard of a grasping evaluation.

Light module (no torch, no pybullet): imported at submit time to validate the shard.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from backend.config_json import JsonConfig, require
from backend.grasping.config import GraspEvalConfig

__all__ = ["GraspShardConfig"]


@dataclass(frozen=True)
class GraspShardConfig(JsonConfig):
    """Every trial of one model on one seed of one scenario, written to its own folder (merged by the driver)."""

    eval: GraspEvalConfig = field(default_factory=GraspEvalConfig)  # one model, one seed, workers 1
    out: str = ""  # the shard's folder (trials.jsonl there; resumed by a re-queued attempt)
    device: str = "cpu"  # torch device of the model

    _nested = {"eval": GraspEvalConfig}

    def __post_init__(self) -> None:
        c = "GraspShardConfig"
        if isinstance(self.eval, dict):
            object.__setattr__(self, "eval", GraspEvalConfig.from_dict(self.eval))
        require(isinstance(self.eval, GraspEvalConfig), c, "eval", "must be a GraspEvalConfig (or its JSON object)")
        require(len(self.eval.models) == 1 and len(self.eval.seeds) == 1, c, "eval",
                f"must hold one model and one seed, got models {list(self.eval.models)} seeds {list(self.eval.seeds)}")
        require(isinstance(self.out, str) and self.out.strip() != "", c, "out", "must be the shard's folder")
        require(isinstance(self.device, str) and self.device != "", c, "device", "must be a torch device name")
