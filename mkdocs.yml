site_name: epcontrol
site_description: Motor control under Feldman's Equilibrium Point Hypothesis on 3-D finite-element soft bodies
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

hooks:
  - docs/hooks.py

plugins:
  - search
  - gallery:
      examples_dirs: examples/gallery
      gallery_dirs: docs/generated/gallery
      filename_pattern: "/plot_"
      within_subsection_order: FileNameSortKey
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            show_if_no_docstring: false
            filters: ["!^_"]

exclude_docs: |
  hooks.py
  scripts/

nav:
  - Home: index.md
  - Theory: theory.md
  - Protocols:
      - protocols/index.md
      - "P1 force-length, unloading": protocols/force_length.md
      - "P2-P4 the muscle pair": protocols/pair.md
      - "P5 lip protrusion": protocols/lips.md
      - "P6 EP movement": protocols/ep_movement.md
      - "P7 the tongue": protocols/tongue.md
      - Stiffness: protocols/stiffness.md
      - Verification: protocols/verification.md
      - Parameter sweeps: protocols/sweeps.md
  - Environments: envs.md
  - Command line: cli.md
  - Python API tour: python.md
  - Data: data.md
  - Gallery: generated/gallery
  - Performance:
      - performance.md
      - Run times: run_times.md
      - Benchmark results: results.md
      - Solver notes: solver_notes.md
      - RL measurements: rl.md
  - Reliability:
      - reliability.md
      - Reliability report: reliability_report.md
  - Extending epcontrol: extending.md
  - Face and contact notes: face.md
  - Module map: modules.md
  - API reference: api.md
  - Glossary: glossary.md
