site_name: brake-squeal
site_description: Parameter studies of a 4-DOF nonlinear disc-brake squeal model
docs_dir: docs
site_dir: site
theme:
  name: material
  features: [navigation.sections, content.code.copy]
exclude_docs: |
  gen_pages.py
  examples/
  tables.toml
validation:
  links:
    anchors: warn
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.highlight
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
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            docstring_style: google
            show_if_no_docstring: true
            heading_level: 2
            filters: ["!^_[^_]", "!^__all__$", "!^__getattr__$", "!^__dir__$"]
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Study files: study-files.md
  - Figures: figures.md
  - Recordings: recordings.md
  - Operations: operations.md
  - The model and the numerics: MODEL.md
  - Reproducing the paper: paper.md
  - Performance:
      - performance.md
      - Measurement log: performance-log.md
  - Architecture: architecture.md
  - Reference:
      - Study file keys: reference/study-files.md
      - Command line: reference/cli.md
      - Result tables: reference/tables.md
      - Recording entities: reference/recordings.md
      - "API: squeal": api/squeal.md
      - "API: pipeline": api/pipeline.md
