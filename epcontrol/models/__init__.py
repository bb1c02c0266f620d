"""Ready-made bodies: fibre bar, agonist–antagonist pair."""

from .bars import FibreBar, MuscleLaw, MuscleModel, MusclePair, PassiveTissue, pair_theory

__all__ = ["FibreBar", "MuscleLaw", "MuscleModel", "MusclePair", "PassiveTissue", "pair_theory"]
