"""synthesis — symbolic control synthesis and passivity certificates.

Supply rates, storage functions, passivity and skew-symmetry certificates,
coordination laws from inverse dynamics, passive decomposition, passification
transforms and energy tanks. Depends on :mod:`bondgraph` and sympy only.

The verifier (issue 4):

* :mod:`synthesis.supply` — :class:`SupplyRate`, :class:`StorageFunction`;
* :mod:`synthesis.signs` — sign proofs under assumptions and declared facts;
* :mod:`synthesis.definite` — R ⪰ 0 by LDLᵀ;
* :mod:`synthesis.passivity` — :func:`verify_passivity`;
* :mod:`synthesis.certificate` — self-checking certificates and counterexamples;
* :mod:`synthesis.counterexample` — the seeded search;
* :mod:`synthesis.skew` — Ω + Ωᵀ = 0, Ṁ − 2C, J − R, decoupled inertias;
* :mod:`synthesis.compose` — Lemma 1: certificates of parts → the whole;
* :mod:`synthesis.verify` — :func:`verify_model`, what ``bondsynth verify`` calls.

Control synthesis (issue 5):

* :mod:`synthesis.objective` — :func:`read_objective`, the ``[control]`` table;
* :mod:`synthesis.pipeline` — :func:`synthesize`, the steps the file selects →
  :class:`~synthesis.control_law.ControlLaw` (what ``bondsynth synthesize`` prints);
* :mod:`synthesis.valve_coordination` — :func:`coordinate_through_valve`, Eq 25
  through a passified valve (the sign-frozen inverse of the flow law, Eq 9);
* :mod:`synthesis.flywheel` — :func:`flywheel_controller`, the intrinsically
  passive controller with a fictitious flywheel (Eq 28–37, 41), mapped onto a
  plant by :mod:`synthesis.implementation`;
* :mod:`synthesis.locked` — :func:`locked_system_design`, the locked system made
  identical to a desired 4th- or 2nd-order one through the valve (backhoe Eq 20–29, 33);
* :mod:`synthesis.backstepping` — :func:`backstepping_shape_control`, the
  shape system's backstepping law with force estimation (pneumatic seed Eq 34–42);
* :mod:`synthesis.energy_tank` — :func:`energy_tank`, the tank with regular and
  emergency modes (Eq 43–48), :func:`amplification_split` (Eq 16/17);

* :mod:`synthesis.passification` — :func:`passify_valve`, the passification
  transform of a modulated-flow valve with a spool mass (Theorem 1 of Li &
  Krishnaswamy: Eq 17, W_v, K_q/A, Eq 21/22, critical damping);
* :mod:`synthesis.coordination` — :func:`coordination_law`, linear error
  dynamics imposed through the input with the shortest causal path;
* :mod:`synthesis.decomposition` — :func:`passive_decomposition`,
  :func:`decompose_model`: locked and shape systems (Lee & Li).

Examples
--------
>>> from bondgraph import load_model
>>> verify_model(load_model("rlc_circuit")).holds
True
"""

from .backstepping import (
                            BacksteppingLaw,
                            DefinitenessCondition,
                            ValveCommands,
                            backstepping_shape_control,
                            definiteness_condition,
                            valve_commands,
)
from .certificate import (
                            Counterexample,
                            DissipationTerm,
                            PassivityCertificate,
                            PassivityResult,
)
from .compose import CompositeCertificate, Part, compose, lemma1
from .coordination import CoordinationLaw, coordination_law
from .counterexample import find_counterexample
from .decomposition import (
                            Body,
                            PassiveDecomposition,
                            decompose_model,
                            model_inertia,
                            passive_decomposition,
)
from .definite import PositiveSemidefinite, PSDProof, PSDResult, prove_psd
from .energy_tank import EnergyTank, PowerAmplification, SignProof, amplification_split, energy_tank
from .errors import CertificateError, SynthesisError
from .flywheel import ControllerPort, FlywheelController, HapticDynamics, flywheel_controller
from .control_law import (
                            Command,
                            ControlLaw,
                            Definition,
                            DerivativeEstimate,
                            InternalState,
                            Signal,
                            StepRecord,
)
from .locked import DesiredLockedSystem, LockedSystemDesign, locked_system_design
from .measurement import in_measured, measurement_map
from .objective import PROCEDURES, ControlObjective, StepSpec, read_objective
from .passification import PassifiedValve, passify_valve
from .passification_signed import SignedPassifiedValve, passify_signed_valve
from .pipeline import synthesize
from .valve_coordination import ValveCoordinationLaw, coordinate_through_valve
from .passivity import System, verify_passivity
from .signs import Nonnegative, nonincreasing_fact, prove_nonnegative, prove_nonpositive
from .skew import (
                            InertiaSplit,
                            PortHamiltonianCheck,
                            check_port_hamiltonian,
                            christoffel_C,
                            decoupled_inertia,
                            is_skew_symmetric,
                            mdot_minus_2c_is_skew,
                            skew_conditions,
                            solve_skew_conditions,
)
from .supply import StorageFunction, SupplyRate, SupplyTerm
from .verify import ElementPower, VerifyResult, verify_model

__all__ = [
    "SynthesisError", "CertificateError",
    "SupplyTerm", "SupplyRate", "StorageFunction",
    "Nonnegative", "prove_nonnegative", "prove_nonpositive", "nonincreasing_fact",
    "PositiveSemidefinite", "PSDProof", "PSDResult", "prove_psd",
    "System", "verify_passivity",
    "DissipationTerm", "PassivityCertificate", "Counterexample", "PassivityResult",
    "find_counterexample",
    "is_skew_symmetric", "skew_conditions", "solve_skew_conditions", "christoffel_C",
    "mdot_minus_2c_is_skew", "PortHamiltonianCheck", "check_port_hamiltonian",
    "InertiaSplit", "decoupled_inertia",
    "Part", "CompositeCertificate", "compose", "lemma1",
    "ElementPower", "VerifyResult", "verify_model",
    "PassifiedValve", "passify_valve", "SignedPassifiedValve", "passify_signed_valve", "CoordinationLaw", "coordination_law",
    "Body", "PassiveDecomposition", "passive_decomposition", "decompose_model", "model_inertia",
    "Signal", "Definition", "InternalState", "DerivativeEstimate", "Command", "StepRecord",
    "ControlLaw", "PROCEDURES", "StepSpec", "ControlObjective", "read_objective",
    "measurement_map", "in_measured", "ValveCoordinationLaw", "coordinate_through_valve",
    "synthesize", "DesiredLockedSystem", "LockedSystemDesign", "locked_system_design",
    "BacksteppingLaw", "DefinitenessCondition", "ValveCommands",
    "backstepping_shape_control", "definiteness_condition", "valve_commands", "EnergyTank",
    "PowerAmplification", "SignProof", "amplification_split", "energy_tank", "ControllerPort", "FlywheelController", "HapticDynamics", "flywheel_controller",
]
