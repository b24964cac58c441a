"""Two machines nobody declared, through the whole pipeline (issue 7, item 2).

* ``steer_by_wire_tractor``: a force-feedback steering wheel and a 4-way
  valve (tank back-pressure) on a balanced cylinder, a steering arm and the
  tyres' aligning spring; the slave is angular, behind two transformers, and
  the error is written slave-minus-master.
* ``rope_winch_slider``: a linear slider (its voice-coil bond drawn into the
  coil) commanding a valve, an orbital motor, a gearbox and a drum (three
  transformers) that hoist a payload on an elastic rope; rope and payload are
  storages the controller neither measures nor sets.

Each machine: integral causality with the expected states; a synthesized law
whose composite certificate is proven and rechecked, with the expected parts
and the machine's own supply rate (checked against hand-written force
balances); the coordination law's closed loop from hand-written kinematics;
and ``run_pipeline`` (codegen validated, every scenario simulated) with
criteria on the coordination error, the passivity audit, the faults and the
flywheel.
"""

import csv
import functools
from pathlib import Path

import pytest
import sympy as sp

from bondgraph import assign_causality, derive_state_equations, load_model
from bondgraph.causality import CausalClass
from codegen.report import run_pipeline
import synthesis
from synthesis import synthesize

ROOT = Path(__file__).resolve().parent.parent
MACHINES = ("steer_by_wire_tractor", "rope_winch_slider")

#: states in declaration order (storages, then integrated detectors, as derived)
STATES = {
    "steer_by_wire_tractor": ["p_column_inertia", "theta_sw", "p_spool_mass", "x_sp", "q_tyre",
                              "steer"],
    "rope_winch_slider": ["p_slider", "y_m", "p_spool_body", "x_v", "y_w", "q_rope_spring",
                          "p_payload_mass"],
}
#: the parts of the closed loop's composite certificate
PARTS = {
    "steer_by_wire_tractor": {"valve steer_valve", "controller", "master column_inertia",
                              "storage tyre"},
    "rope_winch_slider": {"valve winch_valve", "controller", "master slider",
                          "storage rope_spring", "storage payload_mass"},
}
COMMANDS = {"steer_by_wire_tractor": ["tau_fb", "solenoid"],
            "rope_winch_slider": ["F_act", "coil"]}
#: scenario -> (largest time for |E| to fall below 10 % of E(0), s; flywheel threshold)
CRITERIA = {
    "steer_by_wire_tractor": {"slalom": 1.0, "rut": 1.0},
    "rope_winch_slider": {"hoist": 1.5},
}
THRESHOLD = {"steer_by_wire_tractor": "w_fw", "rope_winch_slider": "w_th"}


@functools.cache
def graph(name):
    """The machine's model, loaded (and validated) from models/."""
    return load_model(ROOT / "models" / f"{name}.toml")


@functools.cache
def law(name):
    """The machine's control law (cached: synthesis is the slow part, the result is frozen)."""
    return synthesize(graph(name))


def par(name, parameter):
    """The symbol of a parameter of the machine."""
    return next(p.symbol for p in graph(name).parameters if p.name == parameter)


def value(name, parameter):
    """The numeric value of a parameter of the machine."""
    from bondgraph.parameters import parameter_values

    return float(parameter_values(graph(name))[parameter])


def pool(name):
    """Every symbol the law uses, by name (measured signals, definitions, states, parameters)."""
    L = law(name)
    out = {str(s): s for s in L.symbols_needed()}
    out.update({str(d.symbol): d.symbol for d in L.definitions})
    out.update({str(s.symbol): s.symbol for s in L.states})
    out.update({p.name: p.symbol for p in graph(name).parameters})
    return out


def definition(name, symbol):
    """The expression a definition of the law gives ``symbol``."""
    return next(d.expr for d in law(name).definitions if str(d.symbol) == symbol)


def real(*names):
    """Real symbols as the plant's equations use them (states, inputs)."""
    return [sp.Symbol(n, real=True) for n in names]


def _cached_synthesize(g, **options):
    """``synthesize`` answered from :func:`law` for these machines (deterministic and frozen)."""
    for name in MACHINES:
        if g is graph(name):
            return law(name)
    return synthesize(g, **options)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``name -> RunReport`` of the whole pipeline, each machine run once for the module.

    The pipeline's synthesize stage gets the law :func:`law` already derived for the
    symbolic tests (the same call on the same frozen graph), which halves the module's time.
    """
    done = {}

    def get(name):
        if name not in done:
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(synthesis, "synthesize", _cached_synthesize)
                done[name] = run_pipeline(graph(name), tmp_path_factory.mktemp(name) / "out",
                                          validation_samples=10)
        return done[name]
    return get


# -- check and causality ------------------------------------------------------------------------
@pytest.mark.parametrize("name", MACHINES)
def test_every_storage_is_in_integral_causality(name):
    """SCAP assigns integral causality everywhere: no derivative causality, no algebraic loop."""
    c = assign_causality(graph(name))
    assert c.classification == frozenset({CausalClass.INTEGRAL})
    assert not c.algebraic_loops and not c.arbitrary


@pytest.mark.parametrize("name", MACHINES)
def test_state_equations_are_explicit_in_the_expected_states(name):
    """The state equations are explicit, in the storages' and integrated detectors' states."""
    g = graph(name)
    eqs = derive_state_equations(g, assign_causality(g))
    assert eqs.form == "explicit"
    assert sorted(s.name for s in eqs.states) == sorted(STATES[name])


# -- synthesis ------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", MACHINES)
def test_certificate_is_proven_and_rechecks(name):
    """The closed loop's composite certificate holds and its recheck passes exactly."""
    L = law(name)
    assert L.certificate_holds is True
    assert L.certificate.recheck() is True


@pytest.mark.slow
@pytest.mark.parametrize("name", MACHINES)
def test_certificate_has_a_part_for_every_storage(name):
    """Valve, controller, master and every other storage of the machine are certified parts."""
    assert {p.name for p in law(name).certificate.parts} == PARTS[name]


@pytest.mark.slow
@pytest.mark.parametrize("name", MACHINES)
def test_law_sets_every_command_port(name):
    """The law has one command per command port of the model, in port order."""
    assert [c.name for c in law(name).commands] == COMMANDS[name]


@pytest.mark.slow
def test_steer_certificate_supply_is_the_machines_supply_rate():
    """Steer: the certificate's supply is rho*tau_d*omega - M_road*delta' by the force balance."""
    n = "steer_by_wire_tractor"
    A, r, k, rho, J = (par(n, p) for p in ("A_cyl", "r_arm", "k_al", "rho_s", "J_sw"))
    tau_d, p, q = real("tau_d", "p_column_inertia", "q_tyre")
    P = pool(n)["P_cyl"]
    q_valve = next(d for d in law(n).steps if d.name == "spool").result.flow
    # the massless rack and arm: A*r*P = M_road + k_al*q_tyre; the steer rate is Q/(A*r)
    m_road = A * r * P - k * q
    expected = rho * tau_d * p / J - m_road * q_valve / (A * r)
    assert sp.simplify(law(n).certificate.supply.expr - expected) == 0


@pytest.mark.slow
def test_winch_certificate_supply_is_the_machines_supply_rate():
    """Winch: the supply is rho*F_op*v_m - W*v_L - T_dr*omega_d by the drum's torque balance."""
    n = "rope_winch_slider"
    D, N, r, k, rho, m, mL = (par(n, p) for p in ("D_m", "N_g", "r_d", "k_r", "rho_w", "m_lv",
                                                   "m_L"))
    f_op, w, p, q, pl = real("F_op", "W", "p_slider", "q_rope_spring", "p_payload_mass")
    P = pool(n)["P_m"]
    q_valve = next(d for d in law(n).steps if d.name == "valve").result.flow
    # the massless drum: N*D*P = r*k_r*q + T_dr; the drum turns at Q/(D*N)
    t_dr = N * D * P - r * k * q
    expected = rho * f_op * p / m - w * pl / mL - t_dr * q_valve / (D * N)
    assert sp.simplify(law(n).certificate.supply.expr - expected) == 0


@pytest.mark.slow
def test_steer_error_decays_at_its_rate_with_the_static_valve():
    """Steer: with vbar = fdot and x = (F - A P)/K_sp, d/dt err = -l_st*err (kinematics by hand)."""
    n = "steer_by_wire_tractor"
    s = pool(n)
    A, r, N, B, gam, a = (par(n, p) for p in ("A_cyl", "r_arm", "N_sw", "B_sp", "gam_sp",
                                               "A_fb"))
    fx = definition(n, "F_sp").xreplace({s["vbar"]: s["fdot"]})
    x = (fx - a * s["P_cyl"]) / (B * gam)
    rate = s["Kbar_steer_valve"] * x / (A * r) - s["omega_sw"] / N   # delta' = Q/(A r)
    assert sp.simplify(rate + definition(n, "l_st") * s["err"]) == 0


@pytest.mark.slow
def test_winch_error_decays_at_its_rate_with_the_static_valve():
    """Winch: with vbar = fdot and the static valve, d/dt E_w = -l_w*E_w (kinematics by hand)."""
    n = "rope_winch_slider"
    s = pool(n)
    D, N, r, k_w, B, g, a = (par(n, p) for p in ("D_m", "N_g", "r_d", "k_w", "B_v", "g_v",
                                                  "a_fb"))
    fx = definition(n, "F_w").xreplace({s["vbar"]: s["fdot"]})
    x = (fx - a * s["P_m"]) / (B * g)
    rate = k_w * s["v_m"] - r * s["Kbar_winch_valve"] * x / (D * N)   # y_w' = r Q/(D N)
    assert sp.simplify(rate + definition(n, "l_w") * s["E_w"]) == 0


@pytest.mark.slow
def test_steer_demanded_flow_sign_uses_the_positive_branch():
    """Slave-minus-master error: sigma = +1 when l*err - omega/N <= 0 (the flow gain enters +)."""
    n = "steer_by_wire_tractor"
    s = pool(n)
    sigma = definition(n, "sigma_steer_valve")
    at = {s["P_cyl"]: 0, s["err"]: sp.Rational(-1, 100), s["omega_sw"]: 0}
    assert sigma.xreplace(at) == 1
    assert sigma.xreplace({**at, s["err"]: sp.Rational(1, 100)}) == -1


# -- the whole pipeline ------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", MACHINES)
def test_pipeline_certifies_and_validates_the_generated_controller(name, runs):
    """run_pipeline: the certificate rechecks and the compiled C step matches the law."""
    report = runs(name)
    assert report.certificate is True
    assert report.validation["passed"] is True
    assert (report.directory / "report.md").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("name", MACHINES)
def test_every_scenario_is_simulated(name, runs):
    """Every [scenarios] table of the file has metrics."""
    assert set(runs(name).metrics) == set(CRITERIA[name])


@pytest.mark.slow
@pytest.mark.parametrize("name", MACHINES)
def test_coordination_error_falls(name, runs):
    """|E| falls below 10 % of E(0) in time and stays small (RMS after settle < E(0)/4)."""
    for scenario, limit in CRITERIA[name].items():
        m = runs(name).metrics[scenario]
        assert m["fall_time"] is not None and m["fall_time"] <= limit, scenario
        assert m["error_rms"] < abs(m["error_initial"]) / 4, scenario


@pytest.mark.slow
@pytest.mark.parametrize("name", MACHINES)
def test_passivity_audit_is_nonnegative_up_to_the_sampling_defect(name, runs):
    """min_t (W(0) + int s dt) >= 0 less the reported sampling defect (negative part of D)."""
    for scenario in CRITERIA[name]:
        m = runs(name).metrics[scenario]
        assert m["audit_min"] >= min(m["dissipated_min"], 0.0), scenario


@pytest.mark.slow
@pytest.mark.parametrize("name", MACHINES)
def test_no_faults_and_the_flywheel_stays_above_its_threshold(name, runs):
    """No fault flag is raised and fdot never falls to f_0 (the corrected Eq 37 sizing)."""
    threshold = value(name, THRESHOLD[name])
    for scenario in CRITERIA[name]:
        m = runs(name).metrics[scenario]
        assert m["faults"] == 0, scenario
        assert m["state_output"] == "fdot" and m["state_min"] > threshold, scenario


@pytest.mark.slow
def test_winch_rope_stays_taut(runs):
    """The hoist keeps the rope in tension (the model's taut-rope assumption holds)."""
    path = runs("rope_winch_slider").directory / "simulation" / "hoist" / "trajectory.csv"
    with path.open() as fh:
        rows = list(csv.DictReader(fh))[1:]              # the first data row holds the units
    tension = [float(row["T_rope"]) for row in rows]
    assert len(tension) > 1000 and min(tension) > 0
