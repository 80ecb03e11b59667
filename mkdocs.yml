# The documentation site: `make docs` (mkdocs build --strict) writes it to build/site. Built offline: no plugin
# fetches anything, and the theme loads no web font (theme.font: false).
site_name: twisttilt
site_description: Simulation, control and identification of the twist-tilt over-actuated quadcopter
docs_dir: docs
site_dir: build/site
repo_url: ""
edit_uri: ""
strict: true
exclude_docs: |
  make_images.py
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Fly and read the outputs: tutorials/fly.md
      - Compare the schemes: tutorials/compare.md
      - Identify a vehicle from bench files: tutorials/sysid.md
      - Sweep and tune: tutorials/sweep-tune.md
      - Write a scenario: tutorials/scenario.md
      - Describe a new vehicle: tutorials/vehicle.md
      - Plug in a controller: tutorials/controller.md
  - Conventions: conventions.md
  - Guides:
      - Command line: cli.md
      - Models: models.md
      - Control: control.md
      - Scenarios, payloads and wind: scenarios.md
      - System identification: sysid.md
      - Sweeps and tuning: studies.md
      - Real time and MAVLink: realtime.md
      - Charge and the ESC supply side: charge.md
      - The two joint gearmotors: joint-motors.md
      - Results: results.md
      - Flying every attitude: attitude.md
      - Hardware realism: hardware.md
      - Performance: performance.md
      - Code layout: layout.md
  - File formats:
      - Vehicle file: formats/vehicle.md
      - Scenario file: formats/scenario.md
      - Gain file: formats/gains.md
      - Bench CSV files: formats/bench.md
  - API reference: api.md
theme:
  name: material
  font: false
  features:
    - content.code.copy
    - navigation.sections
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
