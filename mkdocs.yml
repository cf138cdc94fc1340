# The docs site (issue 31): `mkdocs build --strict` (tests/test_docs.py runs it).
# docs/reference/*.md are generated: `python docs/gen_reference.py`.
site_name: harness
site_description: Reproducible LiDAR semantic segmentation with little training data (3PNet and baselines)
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
exclude_docs: |
  gen_reference.py
  screenshots.py
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Concepts: concepts.md
  - Real data: real-data.md
  - Reproducing on a GPU: gpu.md
  - Label-efficiency curves: curve.md
  - The HTML report: html-report.md
  - Tracking: tracking.md
  - Bad input: bad-input.md
  - The authors' code: authors-code.md
  - Performance: performance.md
  - Testing: testing.md
  - Adding a method: plugins.md
  - Where things are: layout.md
  - Reference:
      - Commands: reference/cli.md
      - Configuration keys: reference/config.md
