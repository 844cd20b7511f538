"""The block registry: :data:`BLOCKS`, CLI name -> component class, for every block of
:mod:`rtl.units` (one item per clock, a function of :mod:`model.blocks` each) and the folded,
streaming processor of :mod:`rtl.stream`.  It is the only registry: the sidecar, the
simulators, synthesis and the CLI's block choices read it (and each class's descriptor:
``ITEM``, ``UNIT``, ``SUB_UNITS``, ``STREAM``, ``default(cfg)`` and its ports).

Adding a block: its class in :mod:`rtl.units` (ports declared with :func:`rtl.component.P`,
``_datapath`` calling its model function) and one entry here.
"""
from __future__ import annotations

from .component import BIT, CONTROL, P, Port, _Block
from .stream import StreamProcessor
from .units import (BasicBlock, Cheb, CosPhi, Dichotomy, LerpBlock, LerpRow, MatrixBlock, N2, Nk,
                    Normalise, NormalBlock, Processor, Recip, Shade, ShadeInputs)

__all__ = ["BLOCKS", "Port", "P", "BIT", "CONTROL", "_Block", "CosPhi", "Recip", "Cheb", "N2",
           "Nk", "BasicBlock", "Dichotomy", "MatrixBlock", "NormalBlock", "Shade", "Processor",
           "Normalise", "LerpRow", "LerpBlock", "ShadeInputs", "StreamProcessor"]

#: CLI/test names of the blocks (the model function names; ``stream_processor`` the folded
#: processor with valid/ready streams)
BLOCKS = {"cos_phi": CosPhi, "recip": Recip, "cheb": Cheb, "n2": N2, "nk": Nk,
          "basic_block": BasicBlock, "dichotomy": Dichotomy, "matrix_block": MatrixBlock,
          "normal_block": NormalBlock, "shade": Shade, "shade_inputs": ShadeInputs,
          "processor": Processor,
          "normalise": Normalise, "lerp_row": LerpRow, "lerp_block": LerpBlock,
          "stream_processor": StreamProcessor}
