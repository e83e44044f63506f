"""Export of a (fine-tuned) SAM to ONNX and the torch-free runtime that runs it (`python -m backend.export`).

Kept import-free on purpose: `backend.export.runtime` (numpy, OpenCV, onnxruntime) must import without torch.
"""
