site_name: tracking-env
site_description: >-
  Cooperative search and tracking of a moving ground target by UAVs and UGVs among occluding
  buildings: a PettingZoo environment, the paper's planners, and learned policies.
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.suggest
    - toc.follow
  palette:
    - scheme: default
      primary: teal
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      primary: teal
      toggle: {icon: material/brightness-4, name: Light mode}

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The environment: environment.md
  - Real cities: cities.md
  - The model and the paper: model.md
  - Readings of the paper: readings.md
  - Planners: planners.md
  - Evaluation: evaluation.md
  - The paper's figures: figures.md
  - Communication: communication.md
  - Learned policies:
      - Training and the comparison: learned.md
      - Learned leaf values for the planners: leaf-values.md
      - Experiment log: experiment-log.md
  - Libraries:
      - SB3, TorchRL, AgileRL, PettingZoo: libraries.md
      - RLlib and Ray: rllib.md
  - Speed: speed.md
  - Reliability: reliability.md
  - Contributing: contributing.md
  - Changelog: changelog.md
  - API reference:
      - tracking_env: api/tracking_env.md
      - baselines: api/baselines.md
      - training: api/training.md

# The results-tables script lives beside the pages it writes, and a results folder's README (its
# data's attribution, kept beside the data) is not a page either.
exclude_docs: |
  scripts/
  results/**/README.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/scripts/griffe_docstrings.py:MarkdownDocstrings
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
