"""Pinhole camera, projection and screen-space triangle sizes (used by scene sizing and the
renderer)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .api import InputError

__all__ = ["Camera", "auto_camera", "project", "screen_sizes"]


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: ``eye`` looking at ``target`` with ``up``, vertical field of view
    ``fov_deg``, image ``width`` x ``height`` pixels (pixel centres at +0.5)."""

    eye: tuple
    target: tuple
    up: tuple = (0.0, 1.0, 0.0)
    fov_deg: float = 35.0
    width: int = 384
    height: int = 384

    def basis(self):
        eye, tgt = np.asarray(self.eye, float), np.asarray(self.target, float)
        f = tgt - eye
        f /= np.linalg.norm(f)
        r = np.cross(f, np.asarray(self.up, float))
        if np.linalg.norm(r) < 1e-9:                 # looking along up: pick another up
            r = np.cross(f, np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.9 else np.array([1.0, 0, 0]))
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        return eye, r, u, f

    @property
    def focal(self) -> float:
        return 0.5 * self.height / math.tan(math.radians(self.fov_deg) / 2)

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in
                dataclasses.asdict(self).items()}


def auto_camera(vertices, view_dir=(0.3, 0.35, 1.0), up=(0.0, 1.0, 0.0), fov_deg=35.0,
                width=384, height=384) -> Camera:
    """A camera on ``view_dir`` from the centre of the bounding box, far enough for the
    bounding sphere to fill the view."""
    v = np.asarray(vertices, dtype=np.float64)
    c = 0.5 * (v.min(axis=0) + v.max(axis=0))
    rad = float(np.linalg.norm(v - c, axis=1).max()) or 1.0
    d = np.asarray(view_dir, dtype=np.float64)
    if not np.isfinite(d).all() or np.linalg.norm(d) == 0:
        raise InputError(f"view direction must be a non-zero finite vector, not {list(view_dir)}")
    d /= np.linalg.norm(d)
    half = math.radians(fov_deg) / 2 * min(1.0, width / height)
    dist = rad / math.sin(half) * 1.08
    return Camera(tuple((c + d * dist).tolist()), tuple(c.tolist()), tuple(map(float, up)),
                  float(fov_deg), int(width), int(height))


def project(cam: Camera, pts) -> tuple:
    """Pixel coordinates (..., 2) (x right, y down) and view depth (...) of points."""
    eye, r, u, f = cam.basis()
    p = np.asarray(pts, dtype=np.float64) - eye
    x, y, z = p @ r, p @ u, p @ f
    zs = np.where(z > 1e-12, z, 1e-12)
    px = 0.5 * cam.width + cam.focal * x / zs
    py = 0.5 * cam.height - cam.focal * y / zs
    return np.stack([px, py], axis=-1), z


def screen_sizes(cam: Camera, tri_pos) -> dict:
    """Per triangle: ``max_edge_px`` (longest projected edge), ``area_px`` and ``in_view``
    (in front of the camera and overlapping the image)."""
    xy, z = project(cam, tri_pos)
    e = np.linalg.norm(xy - np.roll(xy, 1, axis=1), axis=-1)
    d1, d2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    front = (z > 0).all(axis=1)
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    inside = (hi[:, 0] >= 0) & (lo[:, 0] <= cam.width) & (hi[:, 1] >= 0) & (lo[:, 1] <= cam.height)
    return {"max_edge_px": e.max(axis=1), "area_px": area, "in_view": front & inside}
