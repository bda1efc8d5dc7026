site_name: recede
site_description: Planning in the latent space of learned world models, in PyTorch.
docs_dir: docs
strict: true
exclude_docs: |
  _ext/
hooks:
  - docs/_ext/presets.py
extra_css:
  - stylesheets/extra.css

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Planners: planners.md
  - World models: models.md
  - Recipes:
      - PETS: recipes/pets.md
      - TD-MPC2: recipes/tdmpc2.md
      - MuZero: recipes/muzero.md
      - PlaNet: recipes/planet.md
  - Many runs: sweeps.md
  - Claims: claims.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Overview: api/index.md
      - Planners: api/planners.md
      - Models: api/models.md
      - Objective and control: api/control.md
      - Recipes: api/algos.md
      - Environments: api/envs.md
      - Data: api/data.md
      - Sweeps and reports: api/sweep.md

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
          paths: [src]
          options:
            docstring_style: google
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            filters: ["!^_"]
            heading_level: 2
