"""Networks, training, ONNX export and the inference runtime (docs/method.md).

Kept import-light on purpose: importing ``multicam_drive.models`` or
``multicam_drive.models.runtime`` never imports torch, so the ROS nodes run on ONNX Runtime
alone. The torch parts live in ``multicam_drive.models.networks``, ``.train``, ``.export``
and ``.evaluate_offline``.
"""
from __future__ import annotations

from pathlib import Path

COMMANDS = ('turn_left', 'go_forward', 'turn_right')
ROUTE_MAP_SIZE = 50


def default_weights_dir() -> Path:
    """The folder that holds the shipped ONNX files: ``share/multicam_drive/weights`` of an
    install, ``models/weights`` of a source checkout (:func:`multicam_drive.share.share_dir`)."""
    from multicam_drive.share import share_dir

    return share_dir('weights')
