"""Scene-driven sizing: a mesh in, the smallest processor configuration that shades it to a
given accuracy out (issue 6).

This module only gathers the public names of the steps; each step is a plain function,
tested on its own, in the module of its concern:

1. :mod:`model.mesh` -- loading (:func:`~model.mesh.load_mesh`: OBJ, PLY, STL, OFF or a
   built-in example), validation and repair (:func:`~model.mesh.prepare`; messages name the
   file's own 1-based vertex and face numbers) and vertex normals;
2. :mod:`model.camera` -- the pinhole camera, projection and the screen-space size of each
   triangle;
3. :mod:`model.split` -- the normal spread per triangle and the 1-to-4 splitting of the
   triangles wider than ``theta_max``;
4. :mod:`model.sizing` -- the scene's lights, the accuracy metric
   (:class:`~model.sizing.Evaluator`: under the worst light or the scene's lights), the cost
   metric, the choice of ``theta_max`` and ``w`` and the search
   (:func:`~model.sizing.search`) for the cheapest configuration meeting the target, with
   the proof that every next-cheaper step fails.

The rasteriser that renders the proof is :mod:`model.render`; the command line and the
report are ``chebyshade scene`` (:mod:`gen.scene`).
"""
from __future__ import annotations

from .camera import Camera, auto_camera, project, screen_sizes
from .mesh import (BUILTINS, Mesh, Prepared, SceneError, builtin_names, face_normals_angles,
                   load_mesh, prepare, vertex_normals)
from .sizing import (KNOBS, THETA_LADDER, Evaluator, SearchResult, Target, cheaper, choose_theta,
                     choose_w, cost_of, probe_lights, scene_light, search)
from .split import split_count, split_triangles, spread_deg

__all__ = ["SceneError", "Mesh", "Prepared", "BUILTINS", "builtin_names", "load_mesh",
           "prepare", "vertex_normals", "face_normals_angles", "spread_deg", "Camera", "auto_camera", "project",
           "screen_sizes", "split_triangles", "split_count", "scene_light", "probe_lights",
           "Target", "Evaluator", "cost_of", "cheaper", "THETA_LADDER", "KNOBS",
           "SearchResult", "search", "choose_theta", "choose_w"]
