"""Dataset-level evaluation: one record per (labelled instance, model) with the instance's attributes, and the
breakdowns that say where a model fails and which failures another model fixed or broke.

- `attributes`: what an instance is (area, depth validity, distance, border, occlusion, material) — pure.
- `breakdown`: per-model means, the same by attribute bin, fixed / broken between two models — pure.
- `runner`: prompts every instance deterministically through each model's predictor, writes
  `instances.jsonl` (resumable) and `summary.json`; the CLI is `python -m backend.evaluation`.
"""
