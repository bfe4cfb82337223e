# The documentation site: `mkdocs build --strict` (pip install ".[docs]").
# tests/test_docs_site.py builds it in CI; a page in docs/ left out of `nav`
# fails the strict build (validation.omitted_files), so a new page must be
# listed below: add it to the section it belongs to.
site_name: quadblf
site_description: Constrained nonlinear control of quadrotors (backstepping, adaptive, BLF) on a Parrot Mambo model
docs_dir: docs
strict: true

theme:
  name: material
  font: false          # system fonts: the site makes no request to a font service
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
  palette:
    scheme: default

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - markdown-exec
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - tools/griffe_sphinx_roles.py   # :func:`x` roles shown as `x`
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            filters: public

nav:
  - Home: index.md
  - Tutorials:
      - tutorials/index.md
      - First run: tutorials/getting-started.md
      - Many runs (Monte Carlo): tutorials/batch.md
      - Your own controller: tutorials/custom-controller.md
  - User guide:
      - Reproducing the paper: reproduction.md
      - Controllers: controllers.md
      - References: references.md
      - Gain tuning: tuning.md
      - Adaptive backstepping: adaptive.md
      - BLF backstepping: blf.md
      - Baselines:
          - PID: baselines/pid.md
          - SE(3): baselines/se3.md
          - LQR: baselines/lqr.md
      - "Keeping inside the bounds: MPC, CBF": constraints.md
      - Robustness sweeps: sweeps.md
      - How often the bounds hold: certify.md
      - Sweep summary (example): sweep_robustness_summary.md
      - Reliability: reliability.md
      - GPU batches: gpu.md
      - Gymnasium environments: envs.md
  - Background:
      - Design: design.md
      - Paper errata: paper-errata.md
      - Validation against RotorPy: validation.md
      - Performance: performance.md
      - Testing: testing.md
  - API reference:
      - api/index.md
      - Simulation: api/simulation.md
      - Batches: api/batch.md
      - Controllers: api/control.md
      - Slot names: api/layout.md
      - References: api/references.md
      - Vehicle and plant: api/model.md
      - Constraints and metrics: api/metrics.md
      - Disturbances and wind: api/disturbances.md
      - Plots and animation: api/plots.md
      - Sweeps: api/sweep.md
      - The paper study: api/experiments.md
      - Errors and files: api/errors.md
      - Gain tuning: api/tune.md
      - Gymnasium environments: api/envs.md
      - GPU backend: api/gpu.md
      - RotorPy bridge: api/rotorpy.md
