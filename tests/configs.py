"""Named configurations shared by the tests (narrow and wide ends of the supported range)."""
from chebyshade.model import preset

# orthogonal form: the default preset is the recurrence, so these keep that form covered
NARROW = preset("default").replace(name="narrow", form="orthogonal", normal_frac=10, coef_frac=12,
                                   guard=2, out_bits=6)
WIDE = preset("default").replace(name="wide", form="orthogonal", normal_frac=24, coef_frac=24,
                                 guard=4, out_bits=12)
PAPER_NARROW = preset("paper").replace(name="paper_narrow", normal_frac=10, coef_frac=12, guard=2)

CONFIGS = {"paper": preset("paper"), "default": preset("default"), "narrow": NARROW, "wide": WIDE}
