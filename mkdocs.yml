site_name: drmpc
site_description: "DR-MPC: Deep Residual Model Predictive Control for social robot navigation (Han et al., RA-L 2025)"
docs_dir: docs
site_dir: site
strict: true

exclude_docs: |
  gen_*.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.suggest

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Command line: cli.md
  - Scenario files: scenarios.md
  - Training and outputs: training.md
  - Experiments: experiments.md
  - Runtime and actor-learner: runtime.md
  - Contracts: contracts.md
  - Defaults not in the paper: defaults.md
  - Performance: performance.md
  - Diagnostics: diagnostics.md
  - Results:
      - results.md
      - Table I: results/table1.md
      - Table II: results/table2.md
      - Stress benchmark: results/stress.md
      - Screens: results/screens.md
  - Internal interfaces: interfaces.md
  - Changelog: changelog.md
  - API reference: reference/

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen_ref_pages.py
        - docs/gen_pages.py
  - literate-nav:
      nav_file: SUMMARY.md
  - section-index
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: false
