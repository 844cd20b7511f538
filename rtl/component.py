"""The block descriptor: how a component of this package declares its ports once
(:class:`Port`, :func:`P`) and the common machinery that builds it from a function of
:mod:`model.blocks` run on :class:`rtl.fixed.AmaranthBackend` (:class:`_Block`: ports from the
declarations, checked against the datapath; one build; latency; the fast model of the same
block).  The blocks themselves and the registry are in :mod:`rtl.blocks`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from amaranth.hdl import Module
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from ..model.config import Config
from ..model.fixed import Fmt, IntBackend

from . import dsp as _dsp
from .fixed import AmaranthBackend, AVal

__all__ = ["Port", "P", "BIT", "CONTROL", "_Block"]


#: the one-bit control ports: name -> (role, doc)
CONTROL = {
    "i_valid": ("valid_in", "input beat valid (a new item may be presented every clock; no "
                            "backpressure)"),
    "o_valid": ("valid_out", "i_valid delayed by `latency` clocks (cleared by reset)"),
}


@dataclass(frozen=True)
class Port:
    """The contract of one data port.

    - ``name``: the port (``i_...`` input, ``o_...`` output);
    - ``format``: the name of its element format in ``cfg.derived.formats`` (``bit``: the
      one-bit :data:`BIT` of the flag; ``None`` only for ad-hoc test components) and ``fmt``
      the format itself;
    - ``axes``: ``((axis name, size), ...)``, outermost first, ``()`` for a scalar;
    - ``role``: machine-readable (``normal_a``, ``light_h``, ``k_s``, ``normals``, ``flag``, ...);
    - ``doc``: one line;
    - ``source``: how :func:`rtl.sim.stimulus` makes inputs for it (a key of
      :func:`model.api.quantise_inputs`' result such as ``na`` or ``ks``, ``trace:<signal>``
      for a signal the model computes on edge AB, or a named special).

    Packing: element ``k`` (C order over ``axes``) at bits ``[k*W, (k+1)*W)``."""

    name: str
    format: str | None
    fmt: Fmt
    axes: tuple
    role: str
    doc: str = ""
    source: str | None = None

    @property
    def shape(self) -> tuple:
        return tuple(n for _, n in self.axes)

    @property
    def count(self) -> int:
        return int(np.prod(self.shape)) if self.shape else 1

    @property
    def width(self) -> int:
        return self.count * self.fmt.width

    @property
    def dir(self) -> str:
        return "in" if self.name.startswith("i_") else "out"


@dataclass(frozen=True)
class _Decl:
    """A port as a block declares it, before the configuration resolves format and sizes."""

    name: str
    format: str
    axes: tuple          # axis names, e.g. ("j", "i", "xyz")
    role: str
    doc: str
    source: str | None


def P(name: str, format: str, axes=(), role: str = "data", doc: str = "", source=None) -> _Decl:
    """Declare a data port (see :class:`Port`); axis sizes come from the configuration:
    ``xyz`` = 3, ``t`` = w (points of a row), ``j`` and ``i`` = S (lattice rows/columns)."""
    return _Decl(name, format, tuple(axes), role, doc, source)


#: the format of one-bit data outputs (``o_flag``), named ``bit`` in declarations
BIT = Fmt(False, 1, 0)


def _axis_sizes(cfg: Config) -> dict:
    return {"xyz": 3, "t": cfg.w, "j": cfg.S, "i": cfg.S}


class _Block(wiring.Component):
    """Common machinery: ports from their declarations, one build, latency, software model.

    A block provides ``_inputs()`` and ``_outputs(produced)`` (lists of :func:`P`
    declarations; ``produced`` is the set of output names its datapath returned, for the
    units whose outputs depend on the form) and ``_datapath(be, **inputs)``."""

    #: the processor architectures (``cfg.arch``) the block belongs to
    ARCHS = ("cheb",)
    #: what one input beat is
    ITEM = "item"
    #: a unit block synthesised on its own by ``chebyshade synth --block units``
    UNIT = False
    #: the unit blocks (names in :data:`rtl.blocks.BLOCKS`) that hold every multiplier of
    #: this block: when the block cannot be placed (more DSPs than the device has), the
    #: slowest of them placed alone bounds its Fmax (``chebyshade sweep --synth``)
    SUB_UNITS = ()
    #: valid/ready stream ports (:class:`rtl.stream.StreamProcessor`); these blocks take one
    #: item per clock on ``i_valid``/``o_valid``
    STREAM = False

    def __init__(self, *, cfg: Config):
        if not isinstance(cfg, Config):
            self._MustUse__silence = True     # a failed construction is not an unused design
            raise TypeError(f"cfg must be a model.Config, not {cfg!r}")
        if cfg.arch not in self.ARCHS:
            self._MustUse__silence = True
            raise ValueError(f"{type(self).__name__} is a block of arch {' or '.join(self.ARCHS)}"
                             f"; configuration {cfg.name!r} has arch {cfg.arch!r}")
        self._cfg = cfg
        #: the instantiated multipliers' clock enable (rtl.dsp.dsp_enable at construction),
        #: kept for a rebuild in a later elaborate
        self._dsp_enable = _dsp.current_enable()
        ins = {p.name: p for p in map(self._resolve, self._inputs())}
        try:
            outs = self._dry_run(ins)
        except ValueError:
            self._MustUse__silence = True
            raise
        if not outs:
            self._MustUse__silence = True
            raise ValueError(f"{type(self).__name__}: configuration {cfg.name!r} (form "
                             f"{cfg.form!r}) computes nothing in this block")
        self._ports = {**ins, **outs}
        sig = {"i_valid": In(1)}
        sig.update({n: In(e.width) for n, e in ins.items()})
        sig["o_valid"] = Out(1)
        sig.update({n: Out(e.width) for n, e in outs.items()})
        super().__init__(sig)
        self._module, self._latency = self._build()
        # built eagerly for `latency`; an unused component is reported by its own warning
        self._module._MustUse__silence = True

    @classmethod
    def default(cls, cfg: Config):
        """The block with its default arguments (what ``chebyshade verilog --block`` builds)."""
        return cls(cfg=cfg)

    @classmethod
    def applies(cls, cfg: Config) -> bool:
        """Whether the block exists in ``cfg``'s datapath (its arch; a block may narrow it)."""
        return cfg.arch in cls.ARCHS

    # --- to be provided by each block ---------------------------------------------------
    def _inputs(self) -> list:
        """Declarations (:func:`P`) of the data inputs, in port order."""
        raise NotImplementedError

    def _outputs(self, produced) -> list:
        """Declarations (:func:`P`) of the data outputs, in port order."""
        raise NotImplementedError

    def _datapath(self, be, **inputs) -> dict:
        """Run the model function on backend ``be``; ``{output port: value}``."""
        raise NotImplementedError

    # --- public ---------------------------------------------------------------------------
    @property
    def cfg(self) -> Config:
        return self._cfg

    @property
    def latency(self) -> int:
        """Clock cycles from an input (``i_valid``) to its outputs (``o_valid``)."""
        return self._latency

    @property
    def ports(self) -> dict:
        """``{port: Port}`` for every data port (not ``i_valid``/``o_valid``), in port order."""
        return dict(self._ports)

    #: the same (the name the simulators use)
    elements = ports

    @property
    def inputs(self) -> tuple:
        return tuple(n for n in self._ports if n.startswith("i_"))

    @property
    def outputs(self) -> tuple:
        return tuple(n for n in self._ports if n.startswith("o_"))

    def model(self, inputs: dict) -> dict:
        """The fast model of this block: ``inputs`` maps every input port to a raw int64
        array of shape ``(N, *shape)``; returns the same for every output port."""
        be = IntBackend(self._cfg.rounding, self._cfg.overflow)
        n = None
        vals = {}
        for name in self.inputs:
            e = self._ports[name]
            raw = np.asarray(inputs[name], dtype=np.int64)
            if raw.shape[1:] != e.shape:
                raise ValueError(f"input {name} must have shape (N, {e.shape}), not {raw.shape}")
            n = raw.shape[0]
            vals[name] = be.value(raw, e.fmt)
        res = self._datapath(be, **vals)
        return {k: np.broadcast_to(be.raw_of(v), (n,) + self._ports[k].shape).copy()
                for k, v in res.items()}

    def elaborate(self, platform):
        m, self._module = self._module, None
        if m is None:
            m, _ = self._build()
        return m

    # --- internals --------------------------------------------------------------------------
    def _resolve(self, d) -> Port:
        """A declaration with the configuration's format and axis sizes."""
        if isinstance(d, tuple):          # ad-hoc (test) components: (name, Fmt, shape)
            name, fmt, shape = d
            return Port(name, None, fmt, tuple((f"d{k}", n) for k, n in enumerate(shape)), "data")
        sizes = _axis_sizes(self._cfg)
        if d.format == "bit":
            return Port(d.name, "bit", BIT, (), d.role, d.doc, d.source)
        if d.format not in self._cfg.derived.formats:
            raise ValueError(f"{type(self).__name__}.{d.name}: no derived format {d.format!r}")
        return Port(d.name, d.format, self._cfg.derived.formats[d.format],
                    tuple((a, sizes[a]) for a in d.axes), d.role, d.doc, d.source)

    def _dry_run(self, ins: dict) -> dict:
        """Run the datapath on zeros; the declared outputs must be exactly what it produces,
        in format and shape (a declaration cannot drift from the hardware)."""
        be = IntBackend(self._cfg.rounding, self._cfg.overflow)
        vals = {n: be.value(np.zeros((2,) + e.shape, dtype=np.int64), e.fmt) for n, e in ins.items()}
        res = self._datapath(be, **vals)
        got = {}
        for name, v in res.items():
            shape = np.shape(be.raw_of(v))
            if not shape or shape[0] != 2:
                raise AssertionError(f"{type(self).__name__}.{name}: model output of shape "
                                     f"{shape} has no batch axis")
            got[name] = (v.fmt, tuple(shape[1:]))
        if self._undeclared_outputs():
            return {n: Port(n, None, f, tuple((f"d{k}", m) for k, m in enumerate(sh)), "data")
                    for n, (f, sh) in got.items()}
        outs = {p.name: p for p in map(self._resolve, self._outputs(set(got)))}
        top = type(self).__name__
        if list(outs) != list(got):
            raise ValueError(f"{top}: declared outputs {list(outs)}, the datapath produces "
                             f"{list(got)}")
        for name, p in outs.items():
            if (p.fmt, p.shape) != got[name]:
                raise ValueError(f"{top}.{name}: declared {p.format} {p.fmt} x {p.shape}, the "
                                 f"datapath produces {got[name][0]} x {got[name][1]}")
        return outs

    def _undeclared_outputs(self) -> bool:
        return type(self)._outputs is _Block._outputs

    def _build(self):
        m = Module()
        be = AmaranthBackend(self._cfg, m, enable=self._dsp_enable)
        vals = {n: be.input(getattr(self, n), self._ports[n].fmt, self._ports[n].shape)
                for n in self.inputs}
        res = self._datapath(be, **vals)
        lat = max(v.lat for v in res.values())
        for name, v in res.items():
            e = self._ports[name]
            v = be.delay(v, lat)
            if v.raw.shape != e.shape:        # e.g. a constant output: broadcast it
                v = AVal(np.broadcast_to(v.raw, e.shape), v.fmt, v.lat)
            m.d.comb += getattr(self, name).eq(be.pack(v))
        m.d.comb += self.o_valid.eq(be.delay_valid(self.i_valid, lat))
        be.finish()
        return m, lat

    def _cs(self):
        """The Chebyshev variable's input: ``i_c`` (var ``c``) or ``i_s`` (var ``s``)."""
        v = self._cfg.var
        doc = "c = cos(phi)" if v == "c" else "s = 1 - cos(phi)"
        return P(f"i_{v}", v, (), "cos_phi" if v == "c" else "one_minus_cos_phi", doc,
                 f"trace:{v}")
