site_name: robust-options
site_description: Robust options that compose under any adversarial task (ROSAC, AROSAC; ICML 2023)
docs_dir: docs
strict: true
exclude_docs: |
  _ext/

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections

nav:
  - Home: index.md
  - Environments:
      - The multi-task contract: contract.md
      - Rooms: rooms.md
      - Two-door Rooms: two_doors.md
      - F1/10th Rooms: f110_rooms.md
      - F1/10th Blocked: f110_blocked.md
      - F1/10th Turn: f110_turn.md
      - F1/10th Obstacle Testing: f110_obstacle_testing.md
      - Ant-Rooms (MuJoCo): ant_rooms.md
      - Fetch Pick and Place: pick_place.md
      - F1/10th: f110.md
      - Finite multi-task MDPs: finite.md
      - The stagewise game: game.md
  - Algorithms:
      - ROSAC: rosac.md
      - AROSAC, DAGGER, NAIVE: arosac.md
      - MADDPG, PAIRED: baselines.md
  - Reproducing the paper: reproduce.md
  - Findings, claim by claim: findings.md
  - Evaluation: evaluation.md
  - Ecosystem: ecosystem.md
  - Command line: cli.md
  - API reference: api.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true
