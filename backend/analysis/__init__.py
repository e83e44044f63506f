"""Layer-wise analysis: CKA maths (pure), activation collection (hooks), CKA-guided LoRA rank allocation.

The stable surface: `linear_cka`, `minibatch_cka`, `domain_cka` and their accumulators (`cka`);
`analyze_layers` (`layer_shift`); `LayerSimilarity`, `LayerSimilarityReport` (`report`); `plan_ranks`,
`RankPlan` (`allocation`); `format_table`, `ascii_plot`, `save_png` (`plot`).
"""

from backend.analysis.allocation import STRATEGIES, RankPlan, layer_shapes, lora_params, plan_ranks
from backend.analysis.cka import (CovarianceAccumulator, MinibatchCKA, PairedAccumulator, cka_features, cka_gram,
                                  domain_cka, linear_cka, mean_shift, minibatch_cka)
from backend.analysis.layer_shift import AnalysisConfig, analyze_layers
from backend.analysis.plot import ascii_plot, format_table, save_png
from backend.analysis.report import DEFINITIONS, LayerSimilarity, LayerSimilarityReport

__all__ = [
    "linear_cka", "cka_gram", "cka_features", "minibatch_cka", "domain_cka", "mean_shift", "MinibatchCKA",
    "CovarianceAccumulator", "PairedAccumulator", "AnalysisConfig", "analyze_layers", "LayerSimilarity",
    "LayerSimilarityReport", "DEFINITIONS", "RankPlan", "plan_ranks", "STRATEGIES", "layer_shapes", "lora_params",
    "format_table", "ascii_plot", "save_png",
]
