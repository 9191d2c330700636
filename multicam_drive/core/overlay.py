"""Debug overlay of the perception outputs on the model-input frame (ROS-free, OpenCV).

``draw_overlay`` returns a new RGB image: the horizon (top-quarter line) in blue, the
bottom-pixel line in red (free columns, at or above the horizon, in green), and the head
outputs as text: steering (with an arrow; positive = LEFT) for the center camera,
P(intersection) for the side cameras.
"""
from __future__ import annotations

import cv2
import numpy as np

RED, GREEN, BLUE, WHITE, BLACK = ((255, 40, 40), (40, 220, 40), (60, 120, 255),
                                  (255, 255, 255), (0, 0, 0))


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, BLACK, 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, WHITE, 1, cv2.LINE_AA)


def draw_overlay(rgb: np.ndarray, rows: np.ndarray, steering: float | None = None,
                 p_intersection: float | None = None, horizon_row: float | None = None,
                 free_margin: float = 0.5) -> np.ndarray:
    """The frame (H, W, 3 uint8 RGB) with the bottom-pixel line and the head outputs drawn."""
    img = np.array(rgb, dtype=np.uint8, copy=True, order='C')
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f'rgb: expected (H, W, 3), got {img.shape}')
    h, w = img.shape[:2]
    rows = np.asarray(rows, dtype=np.float64).reshape(-1)
    if rows.shape[0] != w:
        raise ValueError(f'rows: expected {w} columns, got {rows.shape[0]}')
    horizon = h / 4.0 if horizon_row is None else float(horizon_row)
    cv2.line(img, (0, int(round(horizon))), (w - 1, int(round(horizon))), BLUE, 1)
    ys = np.clip(np.round(rows), 0, h - 1).astype(np.int32)
    free = rows <= horizon + free_margin
    for u in range(w):
        img[ys[u], u] = GREEN if free[u] else RED
        if ys[u] + 1 < h:
            img[ys[u] + 1, u] = GREEN if free[u] else RED
    scale = max(0.3, h / 400.0)
    line = max(10, int(h * 0.09))
    if steering is not None:
        s = float(steering)
        _text(img, f'steer {s:+.2f}', (2, line), scale)
        cx, cy = w // 2, h - 6
        tip = (int(round(cx - s * w * 0.3)), cy)
        cv2.arrowedLine(img, (cx, cy), tip, WHITE, 1, tipLength=0.3)
    if p_intersection is not None:
        _text(img, f'P(int) {float(p_intersection):.2f}', (2, line), scale)
    return img
