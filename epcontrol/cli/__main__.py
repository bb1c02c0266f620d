"""``python -m epcontrol.cli``: the ``epcontrol`` command."""

import sys

from .main import main

sys.exit(main())
