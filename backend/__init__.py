"""RepSAM Studio engine: datasets, SAM models, CKA analysis, fine-tuning, evaluation and jobs."""

__version__ = "0.1.0"
