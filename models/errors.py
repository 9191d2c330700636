"""Error types of the models package (no torch, no onnxruntime import)."""
from __future__ import annotations


class ModelFileError(RuntimeError):
    """A weights file (ONNX or checkpoint) is missing, corrupt or does not match what the
    code expects. The message names the file and what was expected."""


class DatasetError(ValueError):
    """A data set folder is missing, malformed or not in the `multicam_drive.dataset/1`
    format. The message names the file and the field."""
