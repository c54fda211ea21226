site_name: jaxplat
site_description: >-
  A JAX differentiable design-optimisation framework for spacecraft piezoelectric
  micro-vibration control platforms.
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - toc.follow

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # Several docstrings document two parameters on one line ("a, b: ...")
              # or leave types to the signature; neither is worth a build warning.
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            heading_level: 2
            members_order: source
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite
  - pymdownx.details

# MathJax renders the arithmatex output in the browser. The build never fetches
# this file (no network is needed for `mkdocs build --strict`); without network the
# equations are shown as their LaTeX source.
extra_javascript:
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

nav:
  - Home: index.md
  - Getting started: getting_started.md
  - The model: model.md
  - Paper reproduction: paper_reproduction.md
  - Design optimisation: optimize.md
  - Reaction-wheel sweeps: rwa.md
  - Monte Carlo: montecarlo.md
  - Realistic loop and controllers: realistic_loop.md
  - Robust joint optimisation: robust.md
  - Batching and vmap: batching.md
  - Performance: performance.md
  - Theory:
      - Frame elements and assembly: theory/frame.md
      - Constraints: theory/constraints.md
      - Modal analysis: theory/modal.md
      - Piezo actuators and sensors: theory/piezo.md
      - Reduced state space: theory/statespace.md
      - Sampling and lifting: theory/discrete.md
      - Periodic output feedback: theory/pof.md
      - Disturbances: theory/disturbance.md
      - Response: theory/response.md
  - Exporting the model: export.md
  - Extending jaxplat: extending.md
  - API reference:
      - Overview: api/index.md
      - jaxplat.design: api/design.md
      - jaxplat.errors: api/errors.md
      - jaxplat.frame: api/frame.md
      - jaxplat.clearance: api/clearance.md
      - jaxplat.constraints: api/constraints.md
      - jaxplat.modal: api/modal.md
      - jaxplat.linalg: api/linalg.md
      - jaxplat.subspace: api/subspace.md
      - jaxplat.numerics: api/numerics.md
      - jaxplat.piezo: api/piezo.md
      - jaxplat.statespace: api/statespace.md
      - jaxplat.discrete: api/discrete.md
      - jaxplat.lqr: api/lqr.md
      - jaxplat.pof: api/pof.md
      - jaxplat.disturbance: api/disturbance.md
      - jaxplat.response: api/response.md
      - jaxplat.evalplant: api/evalplant.md
      - jaxplat.loop: api/loop.md
      - jaxplat.realistic: api/realistic.md
      - jaxplat.compensator: api/compensator.md
      - jaxplat.controllers: api/controllers.md
      - jaxplat.paper: api/paper.md
      - jaxplat.optim: api/optim.md
      - jaxplat.scatter: api/scatter.md
      - jaxplat.montecarlo: api/montecarlo.md
      - jaxplat.batching: api/batching.md
      - jaxplat.distributed: api/distributed.md
      - jaxplat.rwa: api/rwa.md
      - jaxplat.runtime: api/runtime.md
      - jaxplat.xla_runtime: api/xla_runtime.md
      - jaxplat.config: api/config.md
      - jaxplat.schema: api/schema.md
      - jaxplat.io: api/io.md
      - jaxplat.plot: api/plot.md
      - jaxplat.studies: api/studies.md
