"""Former home of the muscle-model base, the bar and the pair (split in issue 19): the names
still import from here; new code imports :mod:`epcontrol.models.muscle_model`,
:mod:`epcontrol.models.bar` and :mod:`epcontrol.models.pair` (or :mod:`epcontrol.models`)."""

from .bar import FibreBar  # noqa: F401
from .muscle_model import (ENDS, VANISHING_MATRIX, MuscleLaw, MuscleModel, PassiveTissue, add_muscle,  # noqa: F401
                           add_tissue, clamp, hold_axially)
from .pair import MusclePair, pair_theory  # noqa: F401
