site_name: jaxrl_approx
site_description: Learn to control a real system in a handful of trials from a crude model (bias-corrected DDP in JAX).
docs_dir: docs
exclude_docs: |
  hooks.py
site_dir: site
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Quickstart (notebook): quickstart.ipynb
  - One way per job: jobs.md
  - The command: cli.md
  - Reading the report: report.md
  - Flying it yourself: fly.md
  - The learning loop: learning.md
  - Your model and your real system: systems.md
  - Noisy real systems: noise.md
  - Gymnasium environments: gymnasium.md
  - MuJoCo and dm_control: mujoco.md
  - Many learning problems: many.md
  - Benchmarks: benchmarks.md
  - API:
      - Overview: api/index.md
      - core: api/core.md
      - ddp: api/ddp.md
      - systems: api/systems.md
      - learning: api/learning.md
      - envs: api/envs.md
      - craft: api/craft.md
      - pilots: api/pilots.md
      - report: api/report.md
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: google
            docstring_options:
              # types come from the signatures; "lower, upper: ..." documents two parameters at once
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_submodules: false
markdown_extensions:
  - admonition
  - toc:
      permalink: true
validation:
  links:
    not_found: warn
    unrecognized_links: warn
