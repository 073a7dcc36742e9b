site_name: tiltcal
site_description: Calibration of cameras with a tilted sensor (the generalized radial alignment constraint)
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
exclude_docs: |
  hooks/
not_in_nav: |
  figures/*.md
hooks:
  - docs/hooks/cli_reference.py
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
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Journeys:
      - Points to a camera: points.md
      - Images to a camera: images.md
      - Laser triangulation: laser.md
      - Rigs of cameras: rig.md
      - Fleets: fleet.md
      - OpenCV in and out: opencv.md
  - Reference:
      - CLI: cli.md
      - Python library: library.md
      - Python API: api.md
      - File formats: formats.md
      - Conventions: conventions.md
      - The model and algorithms: model.md
  - Judgment:
      - The gate, the sigmas, the tilt: judgment.md
      - Real data: real-data.md
      - Experiments: experiments.md
      - Benchmarks: benchmarks.md
  - Project:
      - Architecture: architecture.md
      - Tests: testing.md
      - Changelog: changelog.md
