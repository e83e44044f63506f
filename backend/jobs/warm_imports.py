"""What a worker's forkserver imports once for warm job starts (`backend.jobs.warm`): the modules every kind that
runs a model imports first. Importing this module has no other effect."""

from __future__ import annotations

import peft  # noqa: F401
import torch  # noqa: F401
from transformers import SamConfig, SamModel  # noqa: F401

import backend.models.loading  # noqa: F401
import backend.models.predictor  # noqa: F401
import backend.training.trainer  # noqa: F401
