site_name: gpnet-datagen
site_description: Training data for GP-net, 6-DoF parallel-jaw grasp proposals from one depth image
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight
# the scripts and data that live beside the pages are not pages
exclude_docs: |
  hooks/
  *.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
hooks:
  - docs/hooks/generated.py
markdown_extensions:
  - attr_list
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_root_heading: true
            show_source: false
            docstring_style: google
            heading_level: 2
            show_root_full_path: false
            members_order: source
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The command line: cli.md
  - The pipeline:
      - pipeline/index.md
      - Design overview: overview.md
      - Mesh preparation: pipeline/mesh.md
      - Stable poses: pipeline/stable-poses.md
      - Grasps and force closure: pipeline/grasps.md
      - Views and label rows: pipeline/views.md
      - Physics worlds: pipeline/physics.md
      - Collision bodies: collision-bodies.md
      - Defaults and their sources: pipeline/defaults.md
  - Scenes and furniture:
      - Scenes: scenes.md
      - Furniture units: furniture.md
  - Grippers: grippers.md
  - The store:
      - store.md
      - Layout: store-layout.md
      - Reading with zarr alone: store-zarr.md
      - Few keys an object (schema 5): store-keys.md
  - Training: training.md
  - Exporting for the authors' code: export.md
  - Evaluating:
      - Simulated grasp trials: evaluating.md
      - The two trial protocols: protocols.md
      - Checking the labels: audit.md
  - Running on a cluster: cluster.md
  - Reliability:
      - reliability.md
      - Arguments checked first: reliability-arguments.md
  - Benchmarks: benchmarks.md
  - Reproducing a dataset: reproducing.md
  - Known limits: limits.md
  - The code's layout: code-layout.md
  - API reference: api.md
