site_name: torchfuzzy
site_description: Differentiable neuro-fuzzy modules for PyTorch and a batched robot-arm testbed
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            extensions:
              - scripts/docs_rst.py:ReSTRoles
            # the docstrings document related parameters together ("x, y: ..."), which
            # griffe's Google parser reads as one unknown name; types live in the signatures
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Fuzzy layers and rules: guide/layers.md
      - FIS and FLL: guide/fis.md
      - ANFIS, TSK and clustering on your table: guide/tables.md
      - The control architecture: guide/control.md
      - Critics and evaluator-based control: guide/critics.md
      - ADHDP, Gymnasium, PPO and the pendulum: guide/baselines.md
      - The arm world: guide/arm-world.md
      - Scale-out and resumable runs: guide/scale-out.md
      - Reproducing the thesis: guide/thesis.md
  - Results and how they were measured: results.md
  - Layout and development: development.md
  - API reference:
      - Layers and learning: reference/torchfuzzy.md
      - Rules, FIS and FLL: reference/rules.md
      - scikit-learn estimators: reference/sklearn.md
      - Control: reference/control.md
      - The arm world: reference/arm_env.md
extra_javascript:
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js
