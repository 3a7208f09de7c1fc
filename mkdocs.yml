site_name: cogsym
site_description: Robust CBF shared control with operator attention and trust in the loop
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.suggest

exclude_docs: |
  hooks.py
  record.py
  results/data/

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            heading_level: 3
            docstring_style: null
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_if_no_docstring: true
            show_labels: false
            filters: ["!^_"]
            show_signature_annotations: false
            separate_signature: true

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Declaring a model: guides/models.md
      - Your own URDF arm: guides/urdf-arms.md
      - Humans, scenarios and plants: guides/humans-scenarios.md
      - Margins and model uncertainty: guides/margins.md
      - The MPC of problem (15): guides/mpc.md
      - Campaigns on Dask: guides/campaigns.md
      - Replaying a run in 3-D: guides/view.md
      - Exporting and deploying C: guides/export.md
  - Theory:
      - The HOCBF chain: theory/hocbf.md
      - Margins: theory/margins.md
      - Safety and the envelope: theory/safety.md
  - Reliability: reliability.md
  - The paper's study: study.md
  - Results:
      - results/index.md
      - Fast loop: results/fast-loop.md
      - Real time: results/realtime.md
      - Performance: results/performance.md
      - MPC: results/mpc.md
      - Safety campaigns: results/safety-campaigns.md
      - Real arms: results/real-arms.md
  - Assumptions: assumptions.md
  - Glossary: glossary.md
  - API reference: api.md
  - Changelog: changelog.md
