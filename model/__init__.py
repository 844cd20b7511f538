"""chebyshade model: configuration, polynomial fits, float reference and the bit-true
processor model (fast numpy-integer engine and fxpmath reference engine)."""
from .config import Config, ConfigError, preset, PRESETS
from .api import Light, InputError, Result, RawResult, shade_triangles, shade_stream, run_raw, \
    quantise_inputs, validate_triangles
from .fixed import Fmt, FormatError

__all__ = ["Config", "ConfigError", "preset", "PRESETS", "Light", "InputError", "Result",
           "RawResult", "shade_triangles", "shade_stream", "run_raw", "quantise_inputs", "validate_triangles",
           "Fmt", "FormatError"]
