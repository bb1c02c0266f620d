"""Controllers: equilibrium-point sequences and the λ controller, the Hill baseline, and
both as agents (obs -> action) for the envs' reach tasks."""

from .env_agents import EPEnvController, HillEnvController
from .ep import EquilibriumPointController, HillActivationController
from ..commands import lambda_to_rc, rc_to_lambda
from .sequence import EPSequence, ScriptError, Target, TimedScript

__all__ = ["EPEnvController", "EPSequence", "EquilibriumPointController", "HillActivationController",
           "HillEnvController", "ScriptError", "Target", "TimedScript", "lambda_to_rc", "rc_to_lambda"]
