# The documentation site: the docs/*.md pages and an API reference rendered from the docstrings
# (mkdocstrings). Build: `pip install -e ".[docs]"` (the dev extra includes it), then
# `mkdocs build --strict -d /tmp/fmirl-site` (in .ci/run) or `mkdocs serve`.
site_name: torchrl_fmirl
site_description: FM-IRL (flow-matching inverse RL) as TorchRL building blocks
docs_dir: docs
site_dir: site            # the default output folder (git-ignored); CI builds outside the tree
theme:
  name: readthedocs
exclude_docs: |
  __pycache__/
  _ext/
# the pages link to the repository's files (../recipes/..., ../README.md), which the site does not hold
validation:
  links:
    not_found: warn
    unrecognized_links: info
    absolute_links: info

nav:
  - Overview: index.md
  - Guides:
      - The training recipe: recipe.md
      - Composing the components: composition.md
      - Baselines: baselines.md
      - Experts: experts.md
      - Equations: equations.md
      - Reliability: reliability.md
      - Scaling: scaling.md
      - Results: results.md
  - API reference:
      - api/index.md
      - Discriminators and networks: api/modules.md
      - Losses: api/objectives.md
      - Reward transforms: api/transforms.md
      - Training plumbing: api/training.md
      - Environments: api/envs.md
      - Demonstrations: api/data.md
      - Baselines (BC, FM policies): api/baselines.md
      - Test helpers: api/testing.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # the docstrings' Sphinx roles (:class:`X`) become links to the rendered objects
            extensions: [docs/_ext/sphinx_roles.py:SphinxRoles]
            docstring_options:
              # the docstrings document related parameters together (`hidden_dim, num_layers: ...`),
              # which griffe reads as one unknown name; the signature shows the types
              warn_unknown_params: false
              warn_missing_types: false
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_bases: true
            members_order: source
            filters: ["!^_"]
            inherited_members: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            heading_level: 2

markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - fenced_code
