"""Ready-made bodies: fibre bar, agonist–antagonist pair."""

from .bar import FibreBar
from .muscle_model import MuscleLaw, MuscleModel, PassiveTissue
from .pair import MusclePair, pair_theory
from .face import FaceModel, FaceTissue, OOPLaw, badin_face, load_badin
from .lips import LipGeometry, parametric_lips

__all__ = ["FibreBar", "MuscleLaw", "MuscleModel", "MusclePair", "PassiveTissue", "pair_theory",
           "FaceModel", "FaceTissue", "LipGeometry", "OOPLaw", "badin_face", "load_badin", "parametric_lips"]
