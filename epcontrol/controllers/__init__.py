"""Controllers: equilibrium-point sequences and the λ controller, and the Hill baseline (SPEC §2)."""

from .ep import EquilibriumPointController, HillActivationController
from .sequence import EPSequence, ScriptError, Target, TimedScript, lambda_to_rc, rc_to_lambda

__all__ = ["EPSequence", "EquilibriumPointController", "HillActivationController", "ScriptError", "Target",
           "TimedScript", "lambda_to_rc", "rc_to_lambda"]
