"""Elements, bonds and the bond graph: plain frozen values.

A :class:`BondGraph` is built by :func:`bondgraph.modelfile.load_model` (or by
hand) and never mutated afterwards. Algorithms are functions over it.

Examples
--------
>>> from bondgraph import load_model
>>> g = load_model("mass_spring_damper")
>>> [e.label for e in g.elements][:3]
['Se:F', '1:v_mass', 'I:M']
>>> g.element("M").kind
<ElementKind.I: 'I'>
>>> [s for s in g.state_names()]
['p_M', 'q_K', 'x']
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

import sympy

__all__ = [
    "ElementKind",
    "StoragePort",
    "PortRole",
    "Assumption",
    "Expression",
    "Parameter",
    "Input",
    "Port",
    "Element",
    "Endpoint",
    "Bond",
    "Signal",
    "ExternalPort",
    "Output",
    "BondGraph",
]


class ElementKind(enum.Enum):
    """The closed set of bond-graph element kinds (the ``kind`` key of a file)."""

    SE = "Se"
    SF = "Sf"
    MSE = "MSe"
    MSF = "MSf"
    I = "I"  # noqa: E741 - the literature's name
    C = "C"
    R = "R"
    MR = "MR"
    TF = "TF"
    GY = "GY"
    MTF = "MTF"
    MGY = "MGY"
    ZERO = "0"
    ONE = "1"
    DE = "De"
    DF = "Df"
    SS = "SS"
    C_FIELD = "C-field"
    I_FIELD = "I-field"
    IC_FIELD = "IC-field"

    @classmethod
    def parse(cls, text: object) -> "ElementKind":
        """Convert a file's ``kind`` string, or raise ``ValueError`` listing the valid ones."""
        for kind in cls:
            if kind.value == text:
                return kind
        valid = ", ".join(k.value for k in cls)
        raise ValueError(f"unknown element kind {text!r}; valid kinds are {valid}")

    # -- classification -------------------------------------------------
    @property
    def is_source(self) -> bool:
        """Se, Sf, MSe, MSf."""
        return self in _SOURCES

    @property
    def is_modulated(self) -> bool:
        """Elements whose law uses signals: MSe, MSf, MR, MTF, MGY."""
        return self in _MODULATED

    @property
    def is_junction(self) -> bool:
        """0- and 1-junctions."""
        return self in (ElementKind.ZERO, ElementKind.ONE)

    @property
    def is_detector(self) -> bool:
        """De and Df (they carry no power bond)."""
        return self in (ElementKind.DE, ElementKind.DF)

    @property
    def is_field(self) -> bool:
        """C-, I- and IC-fields (named ports)."""
        return self in (ElementKind.C_FIELD, ElementKind.I_FIELD, ElementKind.IC_FIELD)

    @property
    def is_storage(self) -> bool:
        """I, C and the fields."""
        return self in (ElementKind.I, ElementKind.C) or self.is_field

    @property
    def is_two_port(self) -> bool:
        """TF, GY, MTF, MGY (ports ``1`` and ``2``)."""
        return self in (ElementKind.TF, ElementKind.GY, ElementKind.MTF, ElementKind.MGY)

    @property
    def is_one_port(self) -> bool:
        """Sources, I, C, R, MR, SS."""
        return self in _ONE_PORT


_SOURCES = frozenset({ElementKind.SE, ElementKind.SF, ElementKind.MSE, ElementKind.MSF})
_MODULATED = frozenset({ElementKind.MSE, ElementKind.MSF, ElementKind.MR, ElementKind.MTF,
                        ElementKind.MGY})
_ONE_PORT = _SOURCES | {ElementKind.I, ElementKind.C, ElementKind.R, ElementKind.MR, ElementKind.SS}


class StoragePort(enum.Enum):
    """Kind of a field port: inertial (momentum state) or capacitive (displacement state)."""

    I = "I"  # noqa: E741
    C = "C"


class PortRole(enum.Enum):
    """Role of an external port of the machine."""

    OPERATOR = "operator"
    ENVIRONMENT = "environment"
    COMMAND = "command"
    SUPPLY = "supply"


class Assumption(enum.Enum):
    """Sign assumptions a parameter may carry (sympy assumptions)."""

    POSITIVE = "positive"
    NONNEGATIVE = "nonnegative"
    NEGATIVE = "negative"
    NONPOSITIVE = "nonpositive"
    NONZERO = "nonzero"
    REAL = "real"

    def holds(self, value: float) -> bool:
        """Whether a numeric value satisfies the assumption."""
        return {
            Assumption.POSITIVE: value > 0,
            Assumption.NONNEGATIVE: value >= 0,
            Assumption.NEGATIVE: value < 0,
            Assumption.NONPOSITIVE: value <= 0,
            Assumption.NONZERO: value != 0,
            Assumption.REAL: True,
        }[self]


@dataclass(frozen=True)
class Expression:
    """An expression from a model file: its source text and its sympy form.

    Attributes
    ----------
    source : str
        The text as written in the file (written back unchanged).
    value : sympy.Basic
        The parsed expression (a scalar, or an ``ImmutableMatrix``).
    """

    source: str
    value: Any

    @property
    def free_names(self) -> frozenset[str]:
        """Names of the free symbols of the expression."""
        return frozenset(s.name for s in self.value.free_symbols)


@dataclass(frozen=True)
class Parameter:
    """A model parameter: a symbol with an optional value, a unit and assumptions."""

    name: str
    value: Expression | None = None
    unit: str = ""
    assumptions: tuple[Assumption, ...] = ()
    range: tuple[float, float] | None = None
    description: str = ""
    shorthand: bool = False  # written as ``name = value`` in the file

    @property
    def symbol(self) -> sympy.Symbol:
        """The sympy symbol, with the declared assumptions."""
        return parameter_symbol(self.name, self.assumptions)


def parameter_symbol(name: str, assumptions: tuple[Assumption, ...]) -> sympy.Symbol:
    """Return the sympy symbol for a parameter with the given assumptions (always real)."""
    kwargs = {"real": True}
    for a in assumptions:
        if a is not Assumption.REAL:
            kwargs[a.value] = True
    return sympy.Symbol(name, **kwargs)


@dataclass(frozen=True)
class Input:
    """An external signal that is not a power source (a command)."""

    name: str
    unit: str = ""
    description: str = ""


@dataclass(frozen=True)
class Port:
    """A named port of an element.

    One-port elements have one port named ``""``; two-ports have ``"1"`` and
    ``"2"``; fields have their declared names, each with a :class:`StoragePort`.
    """

    name: str
    storage: StoragePort | None = None


@dataclass(frozen=True)
class Element:
    """A bond-graph element.

    Attributes
    ----------
    name : str
        The element's name, unique in the model.
    kind : ElementKind
        What it is.
    ports : tuple of Port
        Its power ports (none for detectors, any number for junctions; a
        junction's ports are implicit and listed as empty).
    effort, flow, energy, ratio, mass_matrix, potential : Expression or None
        The constitutive laws the kind takes (see ``docs/model-format.md``).
    initial : mapping of str to Expression
        Initial values of energy variables, keyed by port name (``""`` for a
        one-port storage or a detector).
    at : str or None
        For detectors, the junction or bond they read.
    integrate : bool
        For detectors, whether the signal is the integral of the variable.
    description : str
        Free text.
    """

    name: str
    kind: ElementKind
    ports: tuple[Port, ...] = ()
    effort: Expression | None = None
    flow: Expression | None = None
    energy: Expression | None = None
    ratio: Expression | None = None
    mass_matrix: Expression | None = None
    potential: Expression | None = None
    initial: Mapping[str, Expression] = field(default_factory=lambda: MappingProxyType({}))
    at: str | None = None
    integrate: bool = False
    description: str = ""

    @property
    def label(self) -> str:
        """The engineers' label, e.g. ``I:M``, ``Se:T_q``, ``0:J_PL`` (junctions ``0``/``1``)."""
        return f"{self.kind.value}:{self.name}"

    def port(self, name: str) -> Port:
        """Return the port called ``name`` (``KeyError`` if there is none)."""
        for p in self.ports:
            if p.name == name:
                return p
        raise KeyError(name)

    def state_name(self, port: str = "") -> str | None:
        """Name of the energy variable at ``port`` (``None`` if the port stores nothing)."""
        if self.kind is ElementKind.I:
            return f"p_{self.name}"
        if self.kind is ElementKind.C:
            return f"q_{self.name}"
        if self.kind.is_field:
            p = self.port(port)
            prefix = "p" if p.storage is StoragePort.I else "q"
            return f"{prefix}_{self.name}_{p.name}"
        if self.kind.is_detector and self.integrate:
            return self.name
        return None

    def state_names(self) -> tuple[str, ...]:
        """Energy variables (or the integrated detector state), in port order."""
        if self.kind in (ElementKind.I, ElementKind.C):
            return (self.state_name(""),)
        if self.kind.is_field:
            return tuple(self.state_name(p.name) for p in self.ports)
        if self.kind.is_detector and self.integrate:
            return (self.name,)
        return ()

    def laws(self) -> dict[str, Expression]:
        """The expressions this element carries, by key, in a fixed order."""
        out = {}
        for key in ("effort", "flow", "energy", "ratio", "mass_matrix", "potential"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        return out


@dataclass(frozen=True)
class Endpoint:
    """One end of a bond: an element and, for multiports, a port name."""

    element: str
    port: str = ""

    def __str__(self) -> str:
        return f"{self.element}.{self.port}" if self.port else self.element


@dataclass(frozen=True)
class Bond:
    """A power bond; power ``e·f`` is positive from ``tail`` to ``head`` (the half-arrow)."""

    name: str
    tail: Endpoint
    head: Endpoint
    named: bool = True  # False when the name was generated from the endpoints

    @property
    def effort(self) -> str:
        """Name of the bond's effort variable, ``e_<bond>``."""
        return f"e_{self.name}"

    @property
    def flow(self) -> str:
        """Name of the bond's flow variable, ``f_<bond>``."""
        return f"f_{self.name}"

    def other(self, element: str) -> Endpoint:
        """The endpoint opposite to ``element``."""
        return self.head if self.tail.element == element else self.tail


@dataclass(frozen=True)
class Signal:
    """A signal (activated) bond: the value of ``source`` is available to ``target``."""

    source: str
    target: str


@dataclass(frozen=True)
class ExternalPort:
    """A port of the machine to the outside world (operator, environment, command)."""

    name: str
    element: str
    role: PortRole
    description: str = ""


@dataclass(frozen=True)
class Output:
    """A declared output y = h(x, u)."""

    name: str
    expr: Expression
    unit: str = ""
    description: str = ""
    shorthand: bool = False


@dataclass(frozen=True)
class BondGraph:
    """A machine declared as a bond graph. Plain data; build with :func:`load_model`.

    Attributes
    ----------
    name, description : str
        From the ``[model]`` table.
    parameters, inputs, elements, bonds, signals, ports, outputs : tuple
        In declaration order.
    control, scenarios : mapping
        The ``[control]`` and ``[scenarios]`` tables, verbatim.
    source : str or None
        The file the graph was read from (for messages).
    """

    name: str
    description: str = ""
    parameters: tuple[Parameter, ...] = ()
    inputs: tuple[Input, ...] = ()
    elements: tuple[Element, ...] = ()
    bonds: tuple[Bond, ...] = ()
    signals: tuple[Signal, ...] = ()
    ports: tuple[ExternalPort, ...] = ()
    outputs: tuple[Output, ...] = ()
    control: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    scenarios: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    source: str | None = field(default=None, compare=False)

    # -- look-ups --------------------------------------------------------
    def element(self, name: str) -> Element:
        """The element called ``name`` (``KeyError`` if none)."""
        for e in self.elements:
            if e.name == name:
                return e
        raise KeyError(name)

    def bond(self, name: str) -> Bond:
        """The bond called ``name`` (``KeyError`` if none)."""
        for b in self.bonds:
            if b.name == name:
                return b
        raise KeyError(name)

    def parameter(self, name: str) -> Parameter:
        """The parameter called ``name`` (``KeyError`` if none)."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def bonds_at(self, element: str) -> tuple[Bond, ...]:
        """Bonds with an end at ``element``, in declaration order."""
        return tuple(b for b in self.bonds if element in (b.tail.element, b.head.element))

    def signals_to(self, element: str) -> tuple[Signal, ...]:
        """Signal bonds arriving at ``element``."""
        return tuple(s for s in self.signals if s.target == element)

    def elements_of(self, *kinds: ElementKind) -> tuple[Element, ...]:
        """Elements of the given kinds, in declaration order."""
        return tuple(e for e in self.elements if e.kind in kinds)

    def state_names(self) -> tuple[str, ...]:
        """Names of all energy variables and integrated-detector states, in declaration order.

        (Which of them are independent states is decided by causality.)
        """
        return tuple(s for e in self.elements for s in e.state_names())

    def source_inputs(self) -> tuple[str, ...]:
        """Names of sources without a given value: they are inputs named after the element."""
        return tuple(e.name for e in self.elements
                     if e.kind in (ElementKind.SE, ElementKind.SF)
                     and e.effort is None and e.flow is None)

    def to_networkx(self):
        """A ``networkx.MultiGraph`` view: nodes are elements, edges are power bonds.

        Edge keys are bond names; edge data holds ``bond`` (the :class:`Bond`).
        Node data holds ``element``.
        """
        import networkx as nx

        g = nx.MultiGraph()
        for e in self.elements:
            g.add_node(e.name, element=e)
        for b in self.bonds:
            g.add_edge(b.tail.element, b.head.element, key=b.name, bond=b)
        return g

    def _repr_svg_(self) -> str:
        """Jupyter's rendering: the drawing of :func:`bondgraph.draw.draw_svg` (no strokes).

        For the causal strokes, display
        ``IPython.display.SVG(draw_svg(graph, strokes=assign_causality(graph).strokes()))``.

        Examples
        --------
        >>> g = BondGraph(name="one", elements=(Element("F", ElementKind.SE, ports=(Port(""),)),))
        >>> svg = g._repr_svg_()
        >>> "<svg" in svg and "Se:F" in svg
        True
        """
        from .draw import draw_svg   # draw imports this module

        return draw_svg(self)
