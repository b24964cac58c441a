"""The catalogue of bad inputs: each a small edit of a valid model, a command and its message.

:data:`CASES` is the data; ``tests/test_error_catalogue.py`` runs every case
and compares the message exactly, and ``examples/error_catalogue.py`` writes
``docs/errors.md`` from the same data (:func:`render_markdown`), so the
documented messages are the ones bondsynth prints.

A case's model is its base (:data:`TINY`, or a file of ``models/``) with its
edits applied in order: ``(old, new)`` replaces the first ``old`` by ``new``,
``(None, new)`` appends ``new``. The model is written as ``model.toml`` in an
empty working directory and the command runs there (``MODEL`` in the command
stands for the file); the message is the one line on stderr (for a usage
error, exit status 2, the last line after argparse's usage line).

Examples
--------
>>> case = next(c for c in CASES if c.name == "unknown-kind")
>>> case.command
('check', 'MODEL')
>>> "kind = \\"Q\\"" in model_text(case)
True
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from bondsynth.cli import main
from synthesis.objective import PROCEDURES

ROOT = Path(__file__).resolve().parent.parent
MODEL = "model.toml"

#: The base of most cases: a mass on a spring and a damper, pushed by a force.
TINY = '''[model]
name = "tiny"
description = "a mass on a spring and a damper, pushed by a force"

[parameters]
m = { value = 1.5, unit = "kg", assume = ["positive"] }
k = { value = 20.0, unit = "N/m", assume = ["positive"] }
b = { value = 0.2, unit = "N*s/m", assume = ["nonnegative"], range = [0.0, 1.0] }

[elements.F]
kind = "Se"

[elements.J]
kind = "1"

[elements.M]
kind = "I"
flow = "p_M/m"

[elements.K]
kind = "C"
effort = "k*q_K"

[elements.D]
kind = "R"
effort = "b*f"

[elements.v]
kind = "Df"
at = "J"

[[bonds]]
from = "F"
to = "J"

[[bonds]]
from = "J"
to = "M"

[[bonds]]
from = "J"
to = "K"

[[bonds]]
from = "J"
to = "D"

[ports.hand]
element = "F"
role = "operator"

[outputs]
v = { expr = "v", unit = "m/s" }
'''

#: The base of the [control] and [scenarios] cases (a file of ``models/``).
SERVO = "handwheel_servo_ram"


@dataclass(frozen=True)
class Case:
    """One bad input and the message it gets.

    Attributes
    ----------
    name : str
        A short unique slug.
    group : str
        The section of ``docs/errors.md``.
    description : str
        What is wrong, in one sentence.
    edits : tuple of (str or None, str)
        Applied in order to the base: replace the first ``old`` by ``new``
        (``old`` None: append ``new``).
    command : tuple of str
        The arguments of ``bondsynth``; ``MODEL`` stands for the model file.
    message : str
        The exact line bondsynth prints on stderr.
    base : str
        ``"tiny"`` (:data:`TINY`) or the name of a file of ``models/``.
    status : int
        The exit status: 1 for an error in the model, 2 for a usage error.
    """

    name: str
    group: str
    description: str
    edits: tuple
    command: tuple
    message: str
    base: str = "tiny"
    status: int = 1


def _c(name, group, description, edits, command, message, base="tiny", status=1) -> Case:
    return Case(name, group, description, tuple(edits), tuple(command.split()), message,
                base, status)


_PROCEDURES = ", ".join(sorted(PROCEDURES))
_DEEP = "(" * 250 + "k*q_K" + ")" * 250
_LONG = "+".join(["q_K"] * 250_000)

CASES: tuple[Case, ...] = (
    # -- the file --------------------------------------------------------------------
    _c("toml-syntax", "The file", "a string is not closed", [('kind = "Se"', 'kind = "Se')],
       "check MODEL",
       ("error: model.toml: not a valid TOML file: Illegal character '\\n' (at line "
        "11, column 11)")),
    _c("unknown-table", "The file", "a top-level table bondsynth does not know",
       [(None, "\n[extras]\ncolour = \"red\"\n")], "check MODEL",
       ("error: model.toml: table [extras]: unknown top-level table; valid ones are "
        "model, parameters, inputs, elements, bonds, signals, ports, outputs, "
        "control, scenarios")),
    _c("model-name", "The file", "the model's name is not an identifier",
       [('name = "tiny"', 'name = "tiny model"')], "check MODEL",
       "error: model.toml: table [model]: name 'tiny model' is not an identifier"),
    _c("format-version", "The file", "a format this bondsynth does not read",
       [('name = "tiny"', 'name = "tiny"\nformat = 2')], "check MODEL",
       ("error: model.toml: table [model]: format 2 is not supported; this bondsynth "
        "reads format 1")),
    # -- elements ------------------------------------------------------------------
    _c("unknown-kind", "Elements", "an element kind that does not exist",
       [('kind = "R"', 'kind = "Q"'), ('[[bonds]]\nfrom = "J"\nto = "D"\n', '')],
       "check MODEL",
       ("error: model.toml: element 'D': unknown element kind 'Q'; valid kinds are "
        "Se, Sf, MSe, MSf, I, C, R, MR, TF, GY, MTF, MGY, 0, 1, De, Df, SS, C-field, "
        "I-field, IC-field")),
    _c("missing-kind", "Elements", "an element without a kind",
       [(None, '\n[elements.X]\ndescription = "what is it?"\n')], "check MODEL",
       ("error: model.toml: element 'X': missing key 'kind'; valid kinds are Se, Sf, "
        "MSe, MSf, I, C, R, MR, TF, GY, MTF, MGY, 0, 1, De, Df, SS, C-field, "
        "I-field, IC-field")),
    _c("unknown-element-key", "Elements", "a key the element's kind does not take",
       [('flow = "p_M/m"', 'flow = "p_M/m"\neffort = "1"')], "check MODEL",
       ("error: model.toml: element 'M' (I): unknown key 'effort' for kind I; valid "
        "keys are description, energy, flow, initial")),
    _c("storage-two-laws", "Elements", "an I element with both a law and an energy",
       [('flow = "p_M/m"', 'flow = "p_M/m"\nenergy = "p_M**2/(2*m)"')], "check MODEL",
       ("error: model.toml: element 'M' (I): give exactly one of 'flow' (the law) or "
        "'energy'; found flow, energy")),
    _c("resistor-two-laws", "Elements", "an R element with both an effort and a flow law",
       [('effort = "b*f"', 'effort = "b*f"\nflow = "e/b"')], "check MODEL",
       ("error: model.toml: element 'D' (R): give exactly one law: 'effort' (in f) "
        "or 'flow' (in e); found effort, flow")),
    _c("unicode-name", "Elements", "a name with a non-ASCII letter",
       [('b = { value', '"μ" = 0.3\nb = { value')], "check MODEL",
       ("error: model.toml: parameter 'μ': name 'μ' is not an identifier: use ASCII "
        "letters, digits and '_', starting with a letter, at most 64 characters")),
    _c("reserved-name", "Elements", "a name the expression language reserves",
       [('b = { value', 'pi = 3.0\nb = { value')], "check MODEL",
       ("error: model.toml: parameter 'pi': name 'pi' is reserved; choose another "
        "name")),
    _c("state-prefix", "Elements", "a name that looks like a generated state variable",
       [('b = { value', 'p_0 = 3.0\nb = { value')], "check MODEL",
       ("error: model.toml: parameter 'p_0': name 'p_0' begins with one of p_, q_, "
        "e_, f_, which belong to generated state and bond variables; choose another "
        "name")),
    _c("duplicate-name", "Elements", "a parameter and an element with the same name",
       [('b = { value', 'M = 3.0\nb = { value'), ('flow = "p_M/m"', 'flow = "p_M/m/M"')],
       "check MODEL",
       ("error: model.toml: element 'M': name already declared as a parameter; names "
        "of parameters, inputs and elements must be unique")),
    _c("unbonded-port", "Elements", "an element whose port no bond reaches",
       [(None, '\n[elements.M2]\nkind = "I"\nflow = "p_M2/m"\n')], "check MODEL",
       ("error: model.toml: element 'M2' (I): its port is not bonded; every port "
        "takes exactly one bond")),
    _c("lonely-junction", "Elements", "a junction without bonds",
       [(None, '\n[elements.J2]\nkind = "0"\n')], "check MODEL",
       ("error: model.toml: 0-junction 'J2': has 0 bonds; a junction joins at least "
        "two bonds")),
    _c("integrate-not-bool", "Elements", "a detector's integrate flag that is not a boolean",
       [('at = "J"', 'at = "J"\nintegrate = "yes"')], "check MODEL",
       ("error: model.toml: element 'v' (Df): integrate must be true or false, found "
        "str 'yes'")),
    _c("asymmetric-mass-matrix", "Elements", "a field's mass matrix that is not symmetric",
       [('mass_matrix = "[[a + 2*b*cos(q_arm_th2), c + b*cos(q_arm_th2)]',
         'mass_matrix = "[[a + 2*b*cos(q_arm_th2), c]')], "check MODEL",
       "error: model.toml: element 'arm' (IC-field): mass_matrix is not symmetric",
       base="two_link_arm"),
    # -- bonds ---------------------------------------------------------------------
    _c("bond-unknown-element", "Bonds", "a bond to an element that is not declared",
       [(None, '\n[[bonds]]\nfrom = "J"\nto = "ghost"\n')], "check MODEL",
       ("error: model.toml: bond 'J_ghost': 'to' names element 'ghost', which is not "
        "declared; declared elements are F, J, M, K, D, v")),
    _c("bond-to-detector", "Bonds", "a power bond to a detector",
       [(None, '\n[[bonds]]\nfrom = "J"\nto = "v"\n')], "check MODEL",
       ("error: model.toml: bond 'J_v': 'to' names detector 'v'; detectors carry no "
        "power bond: use 'at' to say what it reads")),
    _c("bond-to-itself", "Bonds", "a bond from a junction to itself",
       [(None, '\n[[bonds]]\nfrom = "J"\nto = "J"\n')], "check MODEL",
       "error: model.toml: bond 'J_J': joins element 'J' to itself"),
    _c("port-bonded-twice", "Bonds", "two bonds at the same port",
       [(None, '\n[[bonds]]\nname = "again"\nfrom = "J"\nto = "M"\n')], "check MODEL",
       ("error: model.toml: element 'M' (I): its port is bonded 2 times ('J_M', "
        "'again'); a port takes exactly one bond")),
    _c("junction-port", "Bonds", "a bond naming a port of a junction",
       [('from = "F"\nto = "J"', 'from = "F"\nto = "J.1"')], "check MODEL",
       ("error: model.toml: bond 'F_J_1': 'to' names port '1' of junction 'J'; "
        "junctions have no named ports")),
    _c("bond-missing-end", "Bonds", "a bond without 'to'",
       [(None, '\n[[bonds]]\nfrom = "J"\n')], "check MODEL",
       ("error: model.toml: bond 5: missing or invalid 'to': expected an element "
        "name or element.port")),
    # -- signals and detectors -----------------------------------------------------
    _c("signal-to-unmodulated", "Signals and detectors", "a signal into an element that "
       "takes none", [(None, '\n[[signals]]\nfrom = "v"\nto = "M"\n')], "check MODEL",
       ("error: model.toml: signal 'v' -> 'M': target 'M' is a I, which takes no "
        "signal; only MSe, MSf, MR, MTF, MGY are modulated")),
    _c("modulated-without-signal", "Signals and detectors", "a modulated element that no "
       "signal reaches", [('kind = "R"', 'kind = "MR"')], "check MODEL",
       ("error: model.toml: element 'D' (MR): is modulated but no signal bond brings "
        "it a signal; add [[signals]] from a detector or input, or use the "
        "unmodulated kind")),
    _c("signal-twice", "Signals and detectors", "the same signal declared twice",
       [(None, '\n[[signals]]\nfrom = "P"\nto = "servo"\n')], "check MODEL",
       "error: model.toml: signal 'P' -> 'servo': declared twice", base=SERVO),
    _c("signal-cycle", "Signals and detectors", "a modulated element feeding itself",
       [(None, '\n[[signals]]\nfrom = "servo"\nto = "servo"\n')], "check MODEL",
       ("error: model.toml: signal 'servo' -> 'servo': source 'servo' is neither a "
        "detector (De, Df) nor a declared input; a signal starts at one of them"),
       base=SERVO),
    _c("signal-unused", "Signals and detectors", "a signal the element's law does not use",
       [(None, '\n[[signals]]\nfrom = "theta"\nto = "servo"\n')], "check MODEL",
       ("error: model.toml: element 'servo' (MSf): receives signal 'theta' but its "
        "law does not use it"),
       base=SERVO),
    _c("detector-wrong-junction", "Signals and detectors", "an effort detector at a "
       "1-junction", [(None, '\n[elements.force]\nkind = "De"\nat = "J"\n')], "check MODEL",
       ("error: model.toml: element 'force' (De): reads 1-junction 'J', which has no "
        "common effort; put a De at a 0-junction, or at a bond")),
    _c("detector-nowhere", "Signals and detectors", "a detector reading nothing that exists",
       [('at = "J"', 'at = "nowhere"')], "check MODEL",
       ("error: model.toml: element 'v' (Df): 'at' = 'nowhere' is neither a junction "
        "nor a bond")),
    _c("signal-to-nothing", "Signals and detectors", "a signal into an element that is not "
       "declared", [(None, '\n[[signals]]\nfrom = "v"\nto = "ghost"\n')], "check MODEL",
       ("error: model.toml: signal 'v' -> 'ghost': target 'ghost' is not a declared "
        "element")),
    # -- ports ------------------------------------------------------------------------
    _c("port-not-source", "Ports", "an external port on a storage element",
       [('element = "F"', 'element = "M"')], "check MODEL",
       ("error: model.toml: port 'hand': element 'M' is a I; an external port is a "
        "source (Se, Sf, MSe, MSf), an SS or an input")),
    _c("port-role", "Ports", "an external port with an unknown role",
       [('role = "operator"', 'role = "boss"')], "check MODEL",
       ("error: model.toml: port 'hand': role 'boss' is not valid; valid roles are "
        "operator, environment, command, supply")),
    _c("port-without-element", "Ports", "an external port that names no element",
       [('element = "F"\n', '')], "check MODEL",
       ("error: model.toml: port 'hand': missing key 'element': a source element or "
        "an input")),
    _c("unused-input", "Ports", "a declared input nothing uses",
       [(None, '\n[inputs.u]\nunit = "V"\n')], "check MODEL",
       ("error: model.toml: input 'u': is declared but no signal, port or output "
        "uses it")),
    _c("output-without-expr", "Ports", "an output table without its expression",
       [('v = { expr = "v", unit = "m/s" }', 'v = { unit = "m/s" }')], "check MODEL",
       "error: model.toml: output 'v': missing key 'expr'"),
    _c("output-name-clash", "Ports", "an output with the name of a parameter",
       [('v = { expr = "v", unit = "m/s" }', 'v = { expr = "v", unit = "m/s" }\nm = "p_M/m"')],
       "check MODEL",
       "error: model.toml: output 'm': has the name of a parameter or input"),
    # -- expressions -----------------------------------------------------------------
    _c("unknown-function", "Expressions", "a function outside the whitelist",
       [('effort = "k*q_K"', 'effort = "k*arctan(q_K)"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': call of 'arctan' is not "
        "allowed: only sqrt, exp, log, sin, cos, tan, tanh, abs, sign, min, max, "
        "where, piecewise may be called")),
    _c("attribute-access", "Expressions", "an attribute access",
       [('effort = "k*q_K"', 'effort = "k*q_K.real"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': attribute accesses are "
        "not allowed ('q_K.real'); use only numbers, declared names, + - * / ** and "
        "the functions sqrt, exp, log, sin, cos, tan, tanh, abs, sign, min, max, "
        "where, piecewise")),
    _c("code-injection", "Expressions", "Python code in an expression",
       [('effort = "k*q_K"', 'effort = "k*q_K + __import__(\'os\').system(\'rm -rf /\')"')],
       "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': call of "
        "'__import__('os').system' is not allowed: only sqrt, exp, log, sin, cos, "
        "tan, tanh, abs, sign, min, max, where, piecewise may be called")),
    _c("dunder-escape", "Expressions", "the classic sandbox escape through __class__",
       [('effort = "k*q_K"', 'effort = "k*q_K + ().__class__.__bases__[0].__subclasses__()"')],
       "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': call of "
        "'().__class__.__bases__[0].__subclasses__' is not allowed: only sqrt, exp, "
        "log, sin, cos, tan, tanh, abs, sign, min, max, where, piecewise may be "
        "called")),
    _c("lambda", "Expressions", "a lambda",
       [('effort = "k*q_K"', 'effort = "(lambda x: k*x)(q_K)"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': call of 'lambda x: k*x' "
        "is not allowed: only sqrt, exp, log, sin, cos, tan, tanh, abs, sign, min, "
        "max, where, piecewise may be called")),
    _c("huge-power", "Expressions", "a power whose value would not fit in memory",
       [('effort = "k*q_K"', 'effort = "k*q_K*9**9**9"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': power '9**9**9' is too "
        "large (its result would exceed 10000 bits)")),
    _c("huge-exponent", "Expressions", "a symbolic power with an enormous exponent",
       [('effort = "k*q_K"', 'effort = "k*q_K**100000"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': exponent in 'q_K**100000' "
        "is too large (at most 1000)")),
    _c("deep-nesting", "Expressions", "250 levels of parentheses",
       [('effort = "k*q_K"', f'effort = "{_DEEP}"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': not a valid expression "
        "(too many nested parentheses) in "
        "'(((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((((...'")),
    _c("deep-signs", "Expressions", "250 nested minus signs",
       [('effort = "k*q_K"', 'effort = "k*' + "-" * 250 + 'q_K"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': expression is nested "
        "deeper than 200 levels")),
    _c("enormous-expression", "Expressions", "an expression of a million characters",
       [('effort = "k*q_K"', f'effort = "k*({_LONG})"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': expression is 1000003 "
        "characters long; at most 20000 are accepted")),
    _c("division-by-zero", "Expressions", "a literal division by zero",
       [('effort = "k*q_K"', 'effort = "k*q_K/0"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': division by zero in "
        "'k*q_K/0'")),
    _c("unknown-name", "Expressions", "a name that is not declared",
       [('effort = "k*q_K"', 'effort = "k*q_K + k2"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': unknown name 'k2'; names "
        "allowed here: b, k, m, q_K")),
    _c("comparison", "Expressions", "a comparison outside where(...)",
       [('effort = "k*q_K"', 'effort = "k*(q_K > 0)"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': comparison 'q_K > 0' is "
        "allowed only as the condition of where(...) or piecewise(...)")),
    _c("string-literal", "Expressions", "a string inside an expression",
       [('effort = "k*q_K"', 'effort = "k*\'q_K\'"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': strings are not allowed "
        "in expressions (\"'q_K'\")")),
    _c("syntax", "Expressions", "an expression that is not one",
       [('effort = "k*q_K"', 'effort = "k*q_K +"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': not a valid expression "
        "(invalid syntax) in 'k*q_K +'")),
    _c("where-arity", "Expressions", "where(...) with two arguments",
       [('effort = "k*q_K"', 'effort = "where(q_K > 0, k*q_K)"')], "check MODEL",
       ("error: model.toml: element 'K' (C), key 'effort': where() takes 3 arguments "
        "(condition, value, otherwise), found 2 in 'where(q_K > 0, k*q_K)'")),
    # -- parameters ------------------------------------------------------------------
    _c("nan-value", "Parameters", "a NaN value",
       [('value = 1.5', 'value = nan')], "check MODEL",
       "error: model.toml: parameter 'm': number nan is not finite"),
    _c("inf-value", "Parameters", "an infinite value",
       [('value = 20.0', 'value = inf')], "check MODEL",
       "error: model.toml: parameter 'k': number inf is not finite"),
    _c("overflowing-value", "Parameters", "a derived value that overflows",
       [('value = 20.0', 'value = "1e308*1e308"')], "check MODEL",
       ("error: model.toml: parameter 'k': value '1e308*1e308' is not a finite real "
        "number")),
    _c("assumption-contradicted", "Parameters", "a value against its assumption",
       [('value = 1.5', 'value = -1.5')], "check MODEL",
       ("error: model.toml: parameter 'm': value -1.5 contradicts the assumption "
        "'positive'")),
    _c("out-of-range", "Parameters", "a value outside its declared range",
       [('value = 0.2', 'value = 2.0')], "check MODEL",
       "error: model.toml: parameter 'b': value 2 lies outside its range [0, 1]"),
    _c("unit-not-text", "Parameters", "a unit that is a number",
       [('unit = "kg"', 'unit = 1')], "check MODEL",
       ("error: model.toml: parameter 'm': unit must be text, e.g. \"N*s/m\", found "
        "int 1")),
    _c("unknown-assumption", "Parameters", "an assumption bondsynth does not know",
       [('assume = ["positive"] }\nk', 'assume = ["happy"] }\nk')], "check MODEL",
       ("error: model.toml: parameter 'm': unknown assumption 'happy'; valid ones "
        "are positive, nonnegative, negative, nonpositive, nonzero, real")),
    _c("parameter-cycle", "Parameters", "two parameters defined by each other",
       [('value = 1.5', 'value = "2*k"'), ('value = 20.0', 'value = "m/2"')],
       "check MODEL",
       ("error: model.toml: parameter 'm': value depends on itself through m -> k -> "
        "m")),
    _c("unused-parameter", "Parameters", "a parameter nothing uses",
       [('b = { value', 'c = 3.0\nb = { value')], "check MODEL",
       ("error: model.toml: parameter 'c': is declared but not used by any law, "
        "value, output, control or scenario; remove it or use it")),
    # -- causality ---------------------------------------------------------------------
    _c("causality-conflict", "Causality", "two flow sources on one 1-junction",
       [('kind = "Se"', 'kind = "Sf"'),
        (None, '\n[elements.G]\nkind = "Sf"\n\n[[bonds]]\nfrom = "G"\nto = "J"\n')],
       "check MODEL",
       ("error: model.toml: 1-junction 'J' has two flow-determining bonds ('F_J', "
        "'G_J'); a 1-junction takes exactly one — check the causality of 'G_J'.")),
    # -- [control] ---------------------------------------------------------------------
    _c("no-control", "[control]", "synthesize a model without [control]", [],
       "synthesize --quiet MODEL",
       ("error: model.toml: the model has no [control] table with 'steps'; declare "
        "the control objective (see docs/model-format.md, 'Control')")),
    _c("unknown-procedure", "[control]", "a step with a procedure that does not exist",
       [('procedure = "flywheel"', 'procedure = "fly_wheel"')],
       "synthesize --quiet MODEL",
       f"error: model.toml: [control.passive] 'procedure' must be one of {_PROCEDURES}; "
       "found 'fly_wheel'", base=SERVO),
    _c("missing-option", "[control]", "a step without a required option",
       [('master_command = "tau_m"\n', '')], "synthesize --quiet MODEL",
       ("error: model.toml: [control.passive] missing key 'master_command' "
        "(procedure 'flywheel')"), base=SERVO),
    _c("unknown-step-table", "[control]", "a step listed without its table",
       [('steps = ["passify", "track", "passive"]',
         'steps = ["passify", "track", "passive", "polish"]')],
       "synthesize --quiet MODEL",
       ("error: model.toml: [control].steps lists the step 'polish' but there is no "
        "table [control.polish]; add one with a 'procedure' key"), base=SERVO),
    _c("unlisted-step-table", "[control]", "a step table that steps does not list",
       [('steps = ["passify", "track", "passive"]', 'steps = ["passify", "track"]')],
       "synthesize --quiet MODEL",
       ("error: model.toml: [control] unknown key or table 'passive'; valid keys: "
        "measured, passivity, ranges, sample_rate, steps, supply and the tables of "
        "the listed steps"), base=SERVO),
    _c("measured-not-output", "[control]", "a measured signal that is not an output",
       [('measured = ["theta",', 'measured = ["angle", "theta",')],
       "synthesize --quiet MODEL",
       ("error: model.toml: [control].measured 'angle' is not a declared output; the "
        "controller measures outputs (declared: P, err, omega, s, theta, v_s, x, x_s)"),
       base=SERVO),
    _c("measured-not-a-name", "[control]", "a measured entry that is not a name",
       [('measured = ["theta",', 'measured = [["theta"],')], "synthesize --quiet MODEL",
       "error: model.toml: [control].measured expected a list of output names, found "
       "['theta'] in it", base=SERVO),
    _c("procedure-not-text", "[control]", "a procedure given as a list",
       [('procedure = "flywheel"', 'procedure = ["flywheel"]')], "synthesize --quiet MODEL",
       f"error: model.toml: [control.passive] 'procedure' must be one of {_PROCEDURES}; "
       "found ['flywheel']", base=SERVO),
    _c("bad-sample-rate", "[control]", "a sample rate that is not a positive number",
       [('sample_rate = 1000.0', 'sample_rate = nan')],
       "synthesize --quiet MODEL",
       ("error: model.toml: [control].sample_rate expected a positive number of Hz, "
        "found nan"), base=SERVO),
    _c("valve-not-element", "[control]", "a step option naming an element that is not there",
       [('valve = "servo"', 'valve = "nozzle"')], "synthesize --quiet MODEL",
       ("error: model.toml: [control.passify].valve expected the name of an element "
        "of the model, found 'nozzle'"),
       base=SERVO),
    _c("control-injection", "[control]", "code injected into a step option",
       [('initial_error = "1.0e-3"', 'initial_error = "__import__(\'os\').getcwd()"')],
       "synthesize --quiet MODEL",
       ("error: model.toml: [control.passive].initial_error: call of "
        "'__import__('os').getcwd' is not allowed: only sqrt, exp, log, sin, cos, "
        "tan, tanh, abs, sign, min, max, where, piecewise may be called"), base=SERVO),
    _c("passivity-injection", "[control]", "code injected into the verifier's storage",
       [(None, '\n[control.passivity]\nstorage = "__import__(\'os\').getcwd()"\n')],
       "verify --quiet MODEL",
       ("error: model.toml: [control.passivity] storage: call of "
        "'__import__('os').getcwd' is not allowed: only sqrt, exp, log, sin, cos, "
        "tan, tanh, abs, sign, min, max, where, piecewise may be called")),
    _c("passivity-unknown-key", "[control]", "a misspelt key of [control.passivity]",
       [(None, '\n[control.passivity]\nstorag = "p_M**2/(2*m)"\n')],
       "verify --quiet MODEL",
       ("error: model.toml: [control.passivity] has unknown key(s) storag; allowed: "
        "assume, psi, roles, scalings, storage, supply")),
    # -- [scenarios] (simulate: synthesizes and builds the controller first) -----------
    _c("scenario-duration", "[scenarios]", "a negative duration",
       [('duration = 4.0', 'duration = -4.0')], "simulate --quiet MODEL -o out",
       ("error: model.toml: scenario 'turn', key 'duration': expected a "
        "positive number, found -4.0"),
       base=SERVO),
    _c("scenario-injection", "[scenarios]", "code injected into an input's law",
       [('load = "2.0e4*x"', 'load = "2.0e4*x + __import__(\'os\').getpid()"')],
       "simulate --quiet MODEL -o out",
       ("error: model.toml: scenario 'turn', key 'inputs.load': call of "
        "'__import__('os').getpid' is not allowed: only sqrt, exp, log, sin, cos, "
        "tan, tanh, abs, sign, min, max, where, piecewise may be called"), base=SERVO),
    _c("scenario-mismatch", "[scenarios]", "a mismatch of a parameter that does not exist",
       [('settle = 0.5', 'settle = 0.5\nmismatch = { K_w = 0.3 }')],
       "simulate --quiet MODEL -o out",
       ("error: model.toml: scenario 'turn', key 'mismatch.K_w': 'K_w' "
        "is not a parameter; expected one of K_v, P_s, m_s, A_c, J_w, k, rho, P_max, "
        "b_s, g_s, a_p, c_E, J_f, w_0"), base=SERVO),
    # -- command line ---------------------------------------------------------------------
    _c("no-such-file", "Command line", "a model file that does not exist", [],
       "check missing.toml",
       "error: missing.toml: no such file"),
    _c("directory", "Command line", "a directory given as the model of a command other "
       "than check, which checks every model file in it", [], "equations ./",
       "error: ./: is a directory; expected a model file (.toml) or an embedded model name"),
    _c("bad-samples", "Command line", "a sample count below one", [],
       "verify MODEL --samples 0",
       "bondsynth verify: error: argument --samples: expected an integer >= 1, got '0'", status=2),
    _c("inverse-unknown-output", "Command line", "an inversion for an output the model "
       "does not declare", [], "inverse MODEL --output ghost --input F",
       ("error: model.toml: unknown output 'ghost'; the outputs of 'tiny' are v "
        "(declared outputs and detectors)")),
    _c("missing-output-option", "Command line", "draw without its required -o", [],
       "draw MODEL",
       "bondsynth draw: error: the following arguments are required: -o/--output", status=2),
    _c("unknown-option", "Command line", "an option the command does not have", [],
       "check MODEL --colour",
       "bondsynth: error: unrecognized arguments: --colour", status=2),
)


def model_text(case: Case) -> str:
    """The model file of ``case``: its base with its edits applied."""
    text = TINY if case.base == "tiny" else (ROOT / "models" / f"{case.base}.toml").read_text()
    for old, new in case.edits:
        if old is None:
            text += new
        else:
            if old not in text:
                raise ValueError(f"case {case.name!r}: the base {case.base!r} does not "
                                 f"contain {old!r}")
            text = text.replace(old, new, 1)
    return text


def run_case(case: Case, directory: Path) -> tuple[int, str]:
    """Write the case's model into ``directory`` (empty), run its command there.

    Returns the exit status and stderr.
    """
    (Path(directory) / MODEL).write_text(model_text(case), encoding="utf-8")
    argv = [MODEL if a == "MODEL" else a for a in case.command]
    err = io.StringIO()
    cwd = os.getcwd()
    os.chdir(directory)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                status = main(argv)
            except SystemExit as exc:
                if isinstance(exc.code, str):
                    print(exc.code, file=sys.stderr)
                status = exc.code if isinstance(exc.code, int) else 1
    finally:
        os.chdir(cwd)
    return status, err.getvalue()


def _shown(text: str) -> str:
    if len(text) > 300:
        return f"{text[:60]}... ({len(text)} characters)"
    return text


def _fence(text: str) -> list[str]:
    return ["```text", *text.splitlines(), "```"]


def render_markdown() -> str:
    """The text of ``docs/errors.md``."""
    out = ["# Error messages", "",
           "Every message below is what `bondsynth` prints on stderr for a small edit of a",
           "valid model: one line per problem, naming the file (`model.toml`), the",
           "element, bond or key, what was expected and what was found; exit status 1",
           "(2 for a command-line usage error, after argparse's usage line). No input",
           "produces a Python traceback (`--traceback` shows one on purpose).",
           "",
           "The catalogue is `tests/error_catalogue.py`: `tests/test_error_catalogue.py`",
           "runs every case and compares the message exactly, and",
           "`examples/error_catalogue.py` regenerates this page from it. Edits are shown",
           "as `-` (the text replaced) and `+` (its replacement); `+` alone appends.",
           "",
           "The base of most cases, `tiny` (a mass on a spring and a damper):", "",
           *_fence(TINY.rstrip("\n")), "",
           "The other cases edit a file of `models/`, named in the case (the `[control]`",
           f"and `[scenarios]` cases edit `models/{SERVO}.toml`).", ""]
    group = None
    for case in CASES:
        if case.group != group:
            group = case.group
            out += [f"## {group}", ""]
        base = "`tiny`" if case.base == "tiny" else f"`models/{case.base}.toml`"
        status = "" if case.status == 1 else f"; exit status {case.status}"
        out += [f"### `{case.name}`", "", f"{case.description[0].upper()}"
                f"{case.description[1:]} (base {base}{status}).", ""]
        if case.edits:
            lines = []
            for old, new in case.edits:
                if old is not None:
                    lines += ["- " + x for x in _shown(old).splitlines()]
                lines += ["+ " + x for x in _shown(new).strip("\n").splitlines()]
            out += _fence("\n".join(lines)) + [""]
        command = " ".join(MODEL if a == "MODEL" else a for a in case.command)
        out += _fence(f"$ bondsynth {command}\n{case.message}") + [""]
    return "\n".join(out)
