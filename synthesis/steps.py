"""The pipeline's ``passify_valve`` and ``coordination_law`` steps.

Each step function takes the pipeline's build state (see
:mod:`synthesis.pipeline`) and the step's :class:`~synthesis.objective.StepSpec`,
runs one procedure, adds its definitions, estimates, commands and certified
parts to the build, and returns the procedure's result.
"""

from __future__ import annotations

import sympy

from .control_law import DerivativeEstimate
from .coordination import coordination_law
from .errors import SynthesisError
from .measurement import in_measured
from .passification import passify_valve
from .valve_coordination import coordinate_through_valve

__all__ = ["passify_step", "coordination_step"]


def passify_step(b, spec):
    """The ``passify_valve`` procedure on the pipeline's build state ``b``."""
    o = spec.options
    pv = passify_valve(b.graph, valve=o["valve"], B=o["B"], A=o["A"], gamma_v=o["gamma_v"],
                       g2=o.get("g2", 0), command=o.get("command", "F_x"))
    if not pv.holds:
        raise SynthesisError(f"{b.src}: [control.{spec.name}] the passified valve "
                             f"'{pv.valve}' is not certified passive:\n{pv.describe()}")
    b.valves[pv.F_x.name] = pv
    b.source_laws.update({u: pv.flow for u in b.eqs_src.inputs if u.name == pv.valve})
    w = pv.F_x - pv.A * pv.P_L
    b.estimates.append(DerivativeEstimate(pv.w_hat_dot, w, f"estimate of d/dt({w}) for "
                                          f"the passified valve '{pv.valve}' (Eq 17)"))
    law = pv.source_value.xreplace({pv.xv_dot: pv.velocity})
    allowed = set(b.measured.values()) | set(b.eqs.parameters) | {pv.F_x, pv.w_hat_dot} \
        | set(pv.B.free_symbols | pv.A.free_symbols | pv.gamma_v.free_symbols
              | pv.g2.free_symbols)
    law = in_measured(law, b.mapping, allowed, what=f"the spool law of '{pv.valve}'",
                      source=b.src)
    b.command(pv.spool_force, law, f"spool force of the passified valve '{pv.valve}' (Eq 17)")
    b.parts.append(("valve " + pv.valve, pv.certificate.certificate, sympy.Integer(1)))
    b.facts.append(f"valve '{pv.valve}': K_sp = {pv.K_sp}, critical gamma_v = "
                   f"{pv.critical_gamma_v}, bandwidth {pv.bandwidth}; certificate "
                   f"{'holds' if pv.holds else 'fails'}")
    return pv


def coordination_step(b, spec):
    """The ``coordination_law`` procedure on the pipeline's build state ``b``."""
    o = spec.options
    through = [n for n in o["inputs"] if n in b.valves]
    plant = [n for n in o["inputs"] if n not in b.valves]
    unknown = [n for n in plant if n not in {u.name for u in b.eqs.inputs}]
    if unknown:
        raise SynthesisError(f"{b.src}: [control.{spec.name}].inputs: {', '.join(unknown)} "
                             "is neither a plant input nor the command of an earlier "
                             "passify_valve step")
    if through:
        if plant:
            raise SynthesisError(f"{b.src}: [control.{spec.name}].inputs mixes a passified "
                                 f"valve's command ({through[0]}) with plant inputs; give one "
                                 "kind")
        pv = b.valves[through[0]]
        law = coordinate_through_valve(b.graph, pv, output=o["output"], gains=o["gains"],
                                       measured=b.objective.measured, equations=b.eqs_src)
        b.define(law.output_symbol, law.output_expr, f"coordination output '{law.output}'")
        b.define(law.sigma, law.sigma_expr, "sign of the demanded valve flow (sgn(0) := +1)")
        b.define(law.flow_gain, law.flow_gain_expr,
                 f"flow gain of '{pv.valve}' at the demanded spool sign (Eq 7, 9)")
        return law
    law = coordination_law(b.graph, output=o["output"], inputs=plant, gains=o["gains"],
                           equations=b.eqs)
    allowed = set(b.measured.values()) | set(b.eqs.parameters) | set(
        sympy.Add(*o["gains"]).free_symbols)
    expr = in_measured(law.law, b.mapping, allowed,
                       what=f"the coordination law through '{law.input}'", source=b.src)
    b.command(law.input, expr, f"coordination law for '{law.output}' "
              f"(relative degree {law.relative_degree})")
    return law
