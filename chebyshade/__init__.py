"""chebyshade: bit-accurate model, Amaranth RTL and Verilog generator for the parallel
Chebyshev per-pixel shading processor (2013).

The repository keeps the three layers in the root folders ``model/``, ``rtl/`` and ``gen/``;
they install as the subpackages of this one:

- :mod:`chebyshade.model`: configuration, fits, float reference, bit-true engines, sweeps,
  scenes (imports nothing of the other two);
- :mod:`chebyshade.rtl`: Amaranth components built from the model's block functions
  (imports :mod:`chebyshade.model` only);
- :mod:`chebyshade.gen`: the ``chebyshade`` command line, Verilog, Verilator, synthesis
  (on top of both).

>>> from chebyshade.model import preset, shade_triangles
"""
__all__ = ["model", "rtl", "gen"]
