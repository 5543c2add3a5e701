site_name: napari-volume-puzzle
site_description: Find spatial patterns in segmented 3D volumes with many per-segment attributes (Volume Puzzle) in napari
docs_dir: docs
strict: true
exclude_docs: |
  *.py
theme:
  name: mkdocs

nav:
  - User guide: index.md
  - Command line: cli.md
  - Scripting (a notebook): scripting.md
  - Batch on a cluster: cluster.md
  - Attribute preparation: attributes.md
  - Finding patterns: patterns.md
  - Rendering: render.md
  - Test data: data.md
  - Compatibility: compat.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Top-level names: api/index.md
      - data: api/data.md
      - auto: api/auto.md
      - transfer: api/transfer.md
      - render: api/render.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/api/griffe_sphinx_roles.py:SphinxRoles
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            heading_level: 2

markdown_extensions:
  - admonition
  - toc:
      permalink: true
