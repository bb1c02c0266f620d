"""epcontrol: Feldman's Equilibrium Point Hypothesis on 3-D finite-element soft bodies."""

__version__ = "0.1.0"
