"""Lumped (1-D) muscle laws: Feldman's λ model and Blemker's Hill-type curves."""

from . import hill, lambda_model

__all__ = ["hill", "lambda_model"]
