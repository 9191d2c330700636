"""Networks, training, ONNX export and the inference runtime (METHOD.md section 1).

Kept import-light on purpose: importing ``models`` or ``models.runtime`` never imports torch,
so the ROS nodes run on ONNX Runtime alone. The torch parts live in ``models.networks``,
``models.train``, ``models.export`` and ``models.evaluate_offline``.
"""
from __future__ import annotations

from pathlib import Path

COMMANDS = ('turn_left', 'go_forward', 'turn_right')
ROUTE_MAP_SIZE = 50


def default_weights_dir() -> Path:
    """The folder that holds the shipped ONNX files (``models/weights``)."""
    return Path(__file__).resolve().parent / 'weights'
