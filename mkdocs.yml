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
  - Your own hardware: your_own_hardware.md
  - The model: model.md
  - Paper reproduction: paper_reproduction.md
  - Design optimisation: optimize.md
  - Reaction-wheel sweeps: rwa.md
  - Monte Carlo: montecarlo.md
  - Realistic loop and controllers: realistic_loop.md
  - Model-based synthesis: synthesis.md
  - Robust joint optimisation: robust.md
  - Batching and vmap: batching.md
  - Performance: performance.md
  - Results:
      - Robust joint optimisation: results/robust.md
      - Performance: results/performance.md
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
      - jaxplat.errors: api/errors.md
      - jaxplat.design: api/design.md
      - kernels:
          - jaxplat.kernels.linalg: api/kernels/linalg.md
          - jaxplat.kernels.subspace: api/kernels/subspace.md
          - jaxplat.kernels.numerics: api/kernels/numerics.md
      - runtime:
          - jaxplat.runtime.process: api/runtime/process.md
          - jaxplat.runtime.xla: api/runtime/xla.md
          - jaxplat.runtime.batching: api/runtime/batching.md
          - jaxplat.runtime.distributed: api/runtime/distributed.md
          - jaxplat.runtime.provenance: api/runtime/provenance.md
          - jaxplat.runtime.cache: api/runtime/cache.md
      - structure:
          - jaxplat.structure.frame: api/structure/frame.md
          - jaxplat.structure.constraints: api/structure/constraints.md
          - jaxplat.structure.modal: api/structure/modal.md
          - jaxplat.structure.piezo: api/structure/piezo.md
          - jaxplat.structure.clearance: api/structure/clearance.md
          - jaxplat.structure.validity: api/structure/validity.md
      - plant:
          - jaxplat.plant.statespace: api/plant/statespace.md
          - jaxplat.plant.evalplant: api/plant/evalplant.md
          - jaxplat.plant.disturbance: api/plant/disturbance.md
          - jaxplat.plant.scatter: api/plant/scatter.md
      - control:
          - jaxplat.control.sampling: api/control/sampling.md
          - jaxplat.control.sampling_rule: api/control/sampling_rule.md
          - jaxplat.control.compensator: api/control/compensator.md
          - jaxplat.control.controllers: api/control/controllers.md
          - jaxplat.control.pof: api/control/pof.md
          - jaxplat.control.lqr: api/control/lqr.md
          - jaxplat.control.loop: api/control/loop.md
          - jaxplat.control.response: api/control/response.md
          - jaxplat.control.riccati: api/control/riccati.md
          - jaxplat.control.synthesis: api/control/synthesis.md
          - jaxplat.control.structured: api/control/structured.md
          - jaxplat.control.design_loops: api/control/design_loops.md
      - analyses:
          - jaxplat.paper: api/paper.md
          - jaxplat.realistic: api/realistic.md
          - jaxplat.montecarlo: api/montecarlo.md
          - jaxplat.rwa: api/rwa.md
      - jaxplat.optim: api/optim.md
      - jaxplat.io: api/io.md
      - jaxplat.plot: api/plot.md
      - app:
          - jaxplat.app.cli: api/app/cli.md
          - jaxplat.app.config: api/app/config.md
          - jaxplat.app.schema: api/app/schema.md
          - jaxplat.app.rundir: api/app/rundir.md
          - jaxplat.app.runcmd: api/app/runcmd.md
          - jaxplat.app.interrupts: api/app/interrupts.md
          - jaxplat.app.studies: api/app/studies.md
