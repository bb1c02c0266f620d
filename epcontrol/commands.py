"""The agonist–antagonist pair's two command spaces, in metres.

Feldman's reciprocal (R) and co-activation (C) commands and the thresholds λ of the two
muscles of rest length L0 are linear in each other:

    λ_ag = L0 − C + R,   λ_ant = L0 − C − R
    R = (λ_ag − λ_ant)/2,   C = L0 − (λ_ag + λ_ant)/2

Defined once here, below the controllers, the envs and :mod:`epcontrol.analysis`, which all
call it.
"""

from __future__ import annotations

__all__ = ["lambda_to_rc", "rc_to_lambda"]


def rc_to_lambda(R: float, C: float, L0: float) -> dict:
    """λ_ag = L0 − C + R, λ_ant = L0 − C − R (m)."""
    return {"agonist": L0 - C + R, "antagonist": L0 - C - R}


def lambda_to_rc(lambda_agonist: float, lambda_antagonist: float, L0: float) -> tuple[float, float]:
    """R = (λ_ag − λ_ant)/2, C = L0 − (λ_ag + λ_ant)/2 (m)."""
    return 0.5 * (lambda_agonist - lambda_antagonist), L0 - 0.5 * (lambda_agonist + lambda_antagonist)
