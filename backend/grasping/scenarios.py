"""The four grasping scenarios as synthetic-domain presets, and the deterministic seed of each trial.

| scenario      | domain preset it starts from | support | objects                                   |
|---------------|------------------------------|---------|-------------------------------------------|
| `standard`    | tabletop (OCID-like)         | table   | 3-6 opaque household objects              |
| `transparent` | transparent (ClearGrasp-like)| table   | glass and clear plastic among a few opaque|
| `clutter`     | clutter (GraspNet-like)      | table   | a dense pile of 10-16 household objects   |
| `bin`         | bin (WISDOM-like)            | bin     | 8-14 household and industrial parts       |

The camera, sensor model and transparency model are the domain's own, so a model meets in the simulator the
domain it was adapted to.
"""

from __future__ import annotations

import hashlib

from backend.data.synthetic.domains import DomainConfig, domain_config
from backend.errors import ConfigError
from backend.grasping.config import SCENARIOS

__all__ = ["scenario_domain", "trial_seed"]

_STANDARD_FAMILIES = ("box", "cylinder", "can", "bottle", "mug", "bowl", "sphere", "torus", "convex")


def scenario_domain(name: str) -> DomainConfig:
    """The synthetic-domain config a scenario's scenes, camera and sensor come from.

    Raises:
        ConfigError: `name` is not one of `SCENARIOS`.
    """
    if name == "standard":
        return domain_config("tabletop", layout="repsam", support="table", n_objects=(3, 6), frames_per_scene=1,
                             trajectory="views", incremental=False, families=_STANDARD_FAMILIES, spread=0.18,
                             distance=(0.6, 0.9), elevation_deg=(45.0, 70.0))
    if name == "transparent":
        return domain_config("transparent")
    if name == "clutter":
        return domain_config("clutter", n_objects=(10, 16))
    if name == "bin":
        return domain_config("bin", n_objects=(8, 14))
    raise ConfigError(f"unknown grasping scenario {name!r}; choose one of {', '.join(SCENARIOS)}")


def trial_seed(scenario: str, seed: int, trial: int) -> list[int]:
    """Entropy for `numpy.random.default_rng` that fixes scene, camera, target and sensor noise of one trial.

    Independent of the model, so every model meets the same scene; stable across processes and Python runs.
    """
    tag = int.from_bytes(hashlib.blake2b(scenario.encode(), digest_size=4).digest(), "little")
    return [tag, int(seed), int(trial)]
