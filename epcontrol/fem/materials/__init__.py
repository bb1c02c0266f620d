"""Constitutive laws (SPEC §1.2–1.4).  Each returns S and ℂ at (cells × quadrature points)."""

from .active import DLMActive, GaussianFibre, HillActive
from .base import Material, Volumetric, check_range, stress_and_tangent
from .fibre import BlemkerFibre, CriscioneShear
from .mooney_rivlin import MooneyRivlin

__all__ = ["BlemkerFibre", "CriscioneShear", "DLMActive", "GaussianFibre", "HillActive", "Material",
           "MooneyRivlin", "Volumetric", "check_range", "stress_and_tangent"]
