site_name: jaxmoc
site_description: Differentiable motion-capture compression in JAX
repo_name: jaxmoc
strict: true
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Command line: cli.md
  - Python API: api.md
  - How it works: how-it-works.md
  - Batch decoding and sampling: batch.md
  - Motion libraries: libraries.md
  - The viewer: viewer.md
  - Research: research.md
  - The .jmoc format: format.md
  - Results and benchmarks: results.md
  - Data and licences: data.md
  - Reference:
      - reference/api.md
      - reference/io.md
      - reference/skeleton.md
      - reference/codec.md
      - reference/batch.md
      - reference/sampler.md
      - reference/library.md
      - reference/editing.md
      - reference/viewer.md
      - reference/ik.md
      - reference/pga.md
      - reference/kinematics.md
      - reference/pyramid.md
      - reference/quaternions.md
      - reference/metrics.md
      - reference/cache.md
      - reference/errors.md
      - reference/research.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            members_order: source
            show_root_heading: true
            filters: ["!^_"]
            show_if_no_docstring: false
            docstring_options:
              warn_missing_types: false
