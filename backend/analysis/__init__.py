"""Layer-wise analysis: CKA maths (pure), activation collection (hooks), CKA-guided LoRA rank allocation.

The stable surface: `linear_cka`, `minibatch_cka`, `domain_cka` and their accumulators (`cka`);
`analyze_layers` (`layer_shift`); `LayerSimilarity`, `LayerSimilarityReport` (`report`); `plan_ranks`,
`RankPlan` (`allocation`); `format_table`, `ascii_plot`, `save_png` (`plot`).

Names are imported lazily (PEP 562) so that light modules of this package, such as the job config in
`backend.analysis.job_config`, can be imported without torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "backend.analysis.allocation": ["STRATEGIES", "RankPlan", "layer_shapes", "lora_params", "plan_ranks"],
    "backend.analysis.cka": ["CovarianceAccumulator", "MinibatchCKA", "PairedAccumulator", "cka_features",
                             "cka_gram", "domain_cka", "linear_cka", "mean_shift", "minibatch_cka"],
    "backend.analysis.layer_shift": ["AnalysisConfig", "analyze_layers"],
    "backend.analysis.plot": ["ascii_plot", "format_table", "save_png"],
    "backend.analysis.report": ["DEFINITIONS", "LayerSimilarity", "LayerSimilarityReport"],
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'backend.analysis' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
