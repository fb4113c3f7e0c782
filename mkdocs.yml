# The rh5opt documentation site: `pip install -e ".[docs]" && mkdocs build --strict`.
# tests/test_docs.py builds it with --strict (every warning, broken link or missing API
# object fails) and checks that every CLI subcommand and public name has its section.
site_name: rh5opt
site_description: Whole-body trajectory optimization for humanoid robots
repo_name: rh5opt
docs_dir: docs
strict: true
# Every link problem is a warning, so --strict fails on it: a missing page, a missing
# #anchor (mkdocs reports those only as info by default), an absolute or unrecognized link.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    primary: indigo

# Not pages: the build's hooks and the notebook runner, the layout redesign's scripts.
exclude_docs: |
  hooks/
  layout/*.py
  layout/*.sh

# Generated sections (docs/hooks/generate.py): the case-file key table from
# rh5opt/case/schema.py and the CLI reference from rh5opt.cli's argument parser.
hooks:
  - docs/hooks/generate.py

plugins:
  - search
  # Notebooks: mkdocs-jupyter (nbconvert underneath), a maintained plugin that renders a
  # notebook's stored outputs, HTML animations included, with the Material theme. It does
  # not run them (execute: false): running the five takes minutes and tests/test_notebooks.py
  # already runs them. It renders the executed copies under docs/notebooks/ that
  # docs/hooks/execute_notebooks.py writes (the sources under notebooks/ are committed
  # without outputs); tests/test_docs.py fails when a copy's cells differ from its source.
  - mkdocs-jupyter:
      execute: false
      cache: false      # no .cache/ in the checkout: converting the five takes seconds
      include: ["notebooks/*.ipynb"]
      include_source: true
      ignore_h1_titles: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # Sphinx roles in the docstrings become code spans (docs/hooks/griffe_rst.py)
            extensions:
              - docs/hooks/griffe_rst.py:RstToMarkdown
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Case files: guide/cases.md
      - Solving and solvers: guide/solving.md
      - Hard constraints and balance verdicts: guide/hard-constraints.md
      - Figures and the 1 kHz file: guide/figures.md
      - ROS 2 bags: guide/ros2.md
      - Simulation: guide/simulation.md
      - MPC: guide/mpc.md
      - The standalone C solver: guide/c-solver.md
      - Studies and Dask: guide/studies.md
      - The viewer and animation: guide/viewer.md
      - Robots and your own URDF: guide/robots.md
      - Reliability: guide/reliability.md
  - Notebooks:
      - Gait design: notebooks/gait_design.ipynb
      - Jump design: notebooks/jump_design.ipynb
      - Capability study: notebooks/capability_study.ipynb
      - Simulation: notebooks/simulation.ipynb
      - Hard constraints: notebooks/hard_constraints.ipynb
      - Your own robot: notebooks/your_own_robot.ipynb
  - Reference:
      - Output files: reference/outputs.md
      - Command line: reference/cli.md
      - Python API: reference/api.md
  - How it works:
      - The symbolic layer: how/symbolic.md
      - Knots: how/knots.md
      - The C runtime: how/runtime.md
      - Speed against Crocoddyl: how/speed.md
      - Package layout: how/layout.md
  - Thesis fidelity: thesis.md
