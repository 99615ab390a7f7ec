# The RiskNav docs: `make docs` builds them with `mkdocs build --strict` (CI too), so a broken
# link, anchor or API reference fails the build. Needs the docs extra: pip install -e ".[docs]".
site_name: RiskNav
site_description: >-
  Risk-aware robot navigation: a Gymnasium environment and a conformal, volume-CBF safety filter.
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.suggest

# docs/hooks/risknav.py: tables generated from the code (config references, presets, bounds, env
# ids) and links into the repository (results/, benchmarks/, studies/, configs/ ...). The hook is not a page.
hooks:
  - docs/hooks/risknav.py
exclude_docs: |
  hooks/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/hooks/griffe_examples.py:ExampleSections
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            filters: ["!^_"]
            show_if_no_docstring: false
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

nav:
  - Home: index.md
  - Environment: environment.md
  - Safety filter:
      - safety-filter/index.md
      - Presets: safety-filter/presets.md
      - Statuses and fail-closed: safety-filter/statuses.md
      - Calibrating your own world: safety-filter/calibration.md
      - Backends and adding a stage: safety-filter/backends.md
      - Configuration reference: safety-filter/config.md
  - Training: training.md
  - Scale: scale.md
  - Command line: cli.md
  - Limits: limits.md
  - Results:
      - results/index.md
      - Paper world: results/paper-world.md
      - Dense world: results/dense.md
      - Corridor world: results/corridor.md
      - Calibration and coverage: results/calibration.md
      - A robot that cannot stop: results/nonstop.md
      - Moving obstacles: results/dynamic.md
      - Moving obstacles, earlier versions: results/dynamic-history.md
      - Moving obstacles, perception oracles: results/dynamic-oracles.md
      - Label-free perception: results/label-free.md
      - Pre-registered tables: results/preregistered.md
      - Pre-registered tables (v5): results/preregistered-v5.md
      - Pre-registered tables (v6): results/preregistered-v6.md
      - Pre-registered tables (v9): results/preregistered-v9.md
      - Pre-registered tables (v8): results/preregistered-v8.md
      - Pre-registered tables (v7): results/preregistered-v7.md
      - Pre-registered tables (predictive-v6): results/preregistered-predictive-v6.md
      - Pre-registered tables (predictive-v8): results/preregistered-predictive-v8.md
      - PPO, shielded and not: results/ppo.md
      - Latency and speed: results/latency.md
      - Training throughput: results/throughput.md
      - Fail-closed and fuzzing: results/fail-closed.md
  - Design:
      - Architecture: ARCHITECTURE.md
      - The math: design/math.md
      - Decisions the paper leaves open: design/decisions.md
  - API reference: reference/api.md
