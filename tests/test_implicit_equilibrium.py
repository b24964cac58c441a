"""The implicit equilibrium x-bar (synthesis/implicit_equilibrium.py) on hand-built chamber laws.

Two chambers on a piston, pressure P_i = c (m_i/V_i)^kappa (adiabatic) or
c m_i/V_i (isothermal), with the atmosphere's constant force: the chain-rule
factor dH/dx at x-bar must vanish on F(x-bar, m) = 0, shown without a closed
form for x-bar, and a wrong exponent anywhere must be refused.
"""

import dataclasses

import pytest
import sympy

from synthesis.errors import SynthesisError
from synthesis.implicit_equilibrium import (ImplicitEquilibrium, implicit_equilibrium,
                                            power_normal_form)

x, xb = sympy.symbols("x xbar", real=True)
m1, m2, c, k, L1, L2, Pa = sympy.symbols("m1 m2 c kappa L1 L2 P_a", positive=True)


def adiabatic(kappa=k):
    """H = sum of m c (m/V)^(kappa-1)/(kappa-1) + P_a x (internal energies plus the atmosphere)."""
    return (c * m1 * (m1 / (L1 + x)) ** (kappa - 1) / (kappa - 1)
            + c * m2 * (m2 / (L2 - x)) ** (kappa - 1) / (kappa - 1) + Pa * x)


def test_adiabatic_chain_factor_vanishes_on_the_constraint():
    """dH/dx at x-bar rewrites exactly to 0 once F(x-bar, m) = 0 is solved for a gas content."""
    H = adiabatic()
    ie = implicit_equilibrium(H, -sympy.diff(H, x), x, (m1, m2), xb)
    assert isinstance(ie, ImplicitEquilibrium)
    assert ie.holds is True and ie.residual == 0 and ie.recheck() is True
    assert ie.solved_for == m1 and not ie.solution.has(m1)


def test_the_solution_inverts_the_chamber_force():
    """The solved gas content gives back the chamber's pressure force e exactly."""
    H = adiabatic()
    ie = implicit_equilibrium(H, -sympy.diff(H, x), x, (m1, m2), xb)
    back = ie.chamber_force.xreplace({ie.solved_for: ie.solution}) - ie.pressure
    assert power_normal_form(back) == 0 or sympy.simplify(power_normal_form(back)) == 0


def test_a_wrong_exponent_in_the_solve_fails_the_recheck():
    """The solution with kappa + 1 for kappa (a corrupted constraint) is refused."""
    H = adiabatic()
    ie = implicit_equilibrium(H, -sympy.diff(H, x), x, (m1, m2), xb)
    (_, shifted), = [(p, v) for p, v in ie.substitution if p == k]
    d = next(iter(shifted.free_symbols))
    bad = dataclasses.replace(ie, solution=ie.solution.xreplace({d: d + 1}))
    assert bad.recheck() is False


def test_a_force_that_is_not_the_storage_gradient_is_not_shown():
    """F from a chamber law with another exponent than H: dH/dx does not vanish on F = 0."""
    H = adiabatic()
    F = -sympy.diff(adiabatic(k + 1), x)
    ie = implicit_equilibrium(H, F, x, (m1, m2), xb)
    assert ie.holds is False and "does not rewrite" in ie.reason


def test_isothermal_chambers_also_hold():
    """The method is not adiabatic-specific: P_i = c m_i/V_i (H = c m ln(m/V) - c m)."""
    H = (c * m1 * sympy.log(m1 / (L1 + x)) + c * m2 * sympy.log(m2 / (L2 - x)) + Pa * x)
    ie = implicit_equilibrium(H, -sympy.diff(H, x), x, (m1, m2), xb)
    assert ie.holds is True and ie.recheck() is True


def test_gas_contents_mixed_in_one_term_are_not_shown_with_the_reason():
    """A force term coupling both gas contents cannot be solved per chamber: the reason says so."""
    H = c * m1 * m2 / (L1 + x) + Pa * x
    ie = implicit_equilibrium(H, -sympy.diff(H, x), x, (m1, m2), xb)
    assert ie.holds is False and ie.recheck() is False
    assert "other gas contents" in ie.reason and "m1" in ie.reason and "m2" in ie.reason
    assert "not shown" in ie.describe()


def test_a_force_without_the_position_is_refused():
    """F must depend on x and a gas content; otherwise a SynthesisError names them."""
    with pytest.raises(SynthesisError, match="must depend on the position"):
        implicit_equilibrium(c * m1, c * m1, x, (m1, m2), xb)


def test_describe_and_dict_name_the_solve_and_the_domain():
    """describe/to_dict give the solved gas content, the substitution and the positivity used."""
    H = adiabatic()
    ie = implicit_equilibrium(H, -sympy.diff(H, x), x, (m1, m2), xb)
    text = ie.describe()
    assert "solved for m1" in text and "L1 + xbar > 0" in text and "kappa - 1 > 0" in text
    d = ie.to_dict()
    assert d["holds"] is True and d["solved_for"] == "m1" and len(d["domain"]) == 4
