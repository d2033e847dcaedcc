site_name: holopose
site_description: 3D pose of a micro-encoded pseudo-periodic pattern from off-axis digital holograms
site_url: ""
repo_name: holopose
docs_dir: docs
site_dir: site
strict: true
not_in_nav: |
  generated/gallery/mg_execution_times.md
copyright: MIT licence. Cite the seed paper and the megarena papers (see Home).

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: light mode

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - mkdocs-click

plugins:
  - search
  - gallery:
      examples_dirs: examples
      gallery_dirs: docs/generated/gallery
      filename_pattern: "/plot_"
      abort_on_example_error: true
      within_subsection_order: FileNameSortKey
      matplotlib_animations: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_root_heading: true
            show_source: false
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorial (runs when the docs build): generated/gallery
  - Concepts:
      - Conventions: concepts/conventions.md
      - The set-up: concepts/setup.md
      - The megarena target: concepts/megarena.md
  - User guide:
      - Reconstruct a hologram: guide/reconstruct.md
      - Z, the in-focus distance: guide/z.md
      - X, Y and alpha: guide/xy.md
      - One frame's pose: guide/pose.md
      - Tracking and live streams: guide/tracking.md
      - Closing a loop: guide/closing-a-loop.md
      - Pose files: guide/pose-files.md
      - Reports: guide/reports.md
      - Simulation and datasets: guide/simulation.md
      - Training your own model: guide/training.md
      - Adapt a learned Z to your instrument: guide/adapt.md
      - Real frames and calibration: real-frames.md
      - The command line: guide/command-line.md
      - File formats: guide/file-formats.md
      - napari: guide/napari.md
  - Results:
      - Overview: results/index.md
      - The simulator: results/simulator.md
      - Z: results/z.md
      - X, Y and alpha: results/xy.md
      - The pose pipeline: results/pipeline.md
  - Models:
      - Shipped models: models/index.md
      - tinygedanken-1: models/tinygedanken-1.md
      - xynet-1 and xynet-2: models/xynet.md
      - The Z networks: models/z-networks.md
  - Reference:
      - Python API: reference/api.md
      - Command line: reference/cli.md
  - Development:
      - Layers and design: development/layers.md
      - Z training history: development/z-training-history.md
      - Status: development/status.md
  - Changelog: changelog.md
