"""chebyshade RTL: Amaranth 0.5 components of the processor's blocks, built by running the
model's block functions (:mod:`model.blocks`) on :class:`rtl.fixed.AmaranthBackend`, and a
simulator harness (:mod:`rtl.sim`) that checks them bit for bit against the fast model.

>>> from chebyshade.model import preset
>>> from chebyshade.rtl.blocks import Processor
>>> p = Processor(cfg=preset("default").replace(pipeline=3))
>>> p.latency            # cycles from i_valid to o_valid (50 for this configuration)
50
"""
from .blocks import (BLOCKS, BasicBlock, Cheb, CosPhi, Dichotomy, LerpBlock, LerpRow, Port,
                     MatrixBlock, N2, Nk, Normalise, NormalBlock, Processor, Recip, Shade)
from .fixed import AmaranthBackend

__all__ = ["AmaranthBackend", "BLOCKS", "Port", "CosPhi", "Recip", "Cheb", "N2", "Nk",
           "BasicBlock", "Dichotomy", "MatrixBlock", "NormalBlock", "Shade", "Processor",
           "Normalise", "LerpRow", "LerpBlock"]
