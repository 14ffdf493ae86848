# The documentation site: the pages of docs/ and an API reference generated from the library's
# docstrings (docs/api.md). Built in CI with warnings as errors: `make docs`.
site_name: simtune
site_description: Simulation-aided policy tuning (GIBO, HCI-GIBO, S-HCI-GIBO)
docs_dir: docs
site_dir: results/site
strict: true
theme:
  name: readthedocs
nav:
  - Library: library.md
  - Tuning a real robot: robot.md
  - API reference: api.md
  - Hyperparameters: hyperparameters.md
  - Departures from the paper: deviations.md
  - Architecture: architecture.md
  - Results:
      - Within-model benchmark: synthetic.md
      - Within-model results: synthetic-results.md
      - Pendulum: pendulum.md
      - Pendulum results: pendulum-results.md
      - fancy_gym: fancy-gym.md
      - Toy figures: toy.md
# The tables next to the figures are data the pages link to, not pages of the site's nav.
not_in_nav: |
  /figures/**
validation:
  omitted_files: warn
  # Pages link to repository files outside docs/ (examples/, src/): valid on the repository,
  # not part of the site.
  not_found: info
  absolute_links: info
  unrecognized_links: info
  anchors: info
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            # The optimizers' constructor signatures are generated from their config fields at
            # import time, which static analysis cannot see: their "Args:" are checked by
            # tests/optimizers/test_configs.py instead.
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
