"""mkdocs hooks: pages that show a table generated from the package at build time.

``<!-- run-times -->`` in a page becomes the run-time table of
``epcontrol/experiments/run_times.csv`` (:func:`epcontrol.run_times.markdown_table`), the same
table ``epcontrol list`` prints and the README carries.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKER = "<!-- run-times -->"


def on_page_markdown(markdown: str, page, config, files) -> str:
    if MARKER not in markdown:
        return markdown
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from epcontrol.run_times import markdown_table

    return markdown.replace(MARKER, markdown_table())
