"""Constitutive laws (docs/theory.md), one per module.  Each returns S and ℂ at (cells × quadrature points)."""

from .base import Material, Volumetric, check_range, stress_and_tangent
from .blemker_fibre import BlemkerFibre
from .criscione_shear import CriscioneShear
from .dlm_active import DLMActive
from .gaussian_fibre import GaussianFibre
from .hill_active import HillActive
from .mooney_rivlin import MooneyRivlin

__all__ = ["BlemkerFibre", "CriscioneShear", "DLMActive", "GaussianFibre", "HillActive", "Material",
           "MooneyRivlin", "Volumetric", "check_range", "stress_and_tangent"]
