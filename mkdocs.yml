# MkDocs + Material: Markdown pages (the files GitHub renders and the example runner reads),
# the CLI from click (mkdocs-click), the API from docstrings (mkdocstrings), the config keys
# from the schema (docs/hooks/config_reference.py). docs/reference/examples.md says more.
site_name: hapticd
site_description: Real-time controller daemon for a 1-DOF impedance haptic device (Levant's differentiator + ΔP passivity control)
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
# Files of docs/ that are not pages: the build's hooks.
exclude_docs: |
  hooks/
# The configuration reference is rendered from the schema at build time.
hooks:
  - docs/hooks/config_reference.py
plugins:
  - search
  # The Python API from the docstrings (griffe reads the sources; nothing is imported).
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            # reST roles (:class:`Log`) in the docstrings as code spans.
            extensions:
              - docs/hooks/rst_roles.py
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  # The CLI reference from the click commands.
  - mkdocs-click
  # A bundled config shown as the file itself (--8<-- "configs/NAME.yaml").
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started:
      - getting-started/index.md
      - Configuration: getting-started/configuration.md
  - Tutorials:
      - The paper's wall hit: tutorials/wall-hit.md
      - δv and Z-width: tutorials/zwidth.md
      - A daemon session: tutorials/daemon.md
      - Interactive sessions: tutorials/interactive.md
      - Live view: tutorials/live-view.md
      - A log in Python: tutorials/analysis.md
      - From a new device to a tuned session: tutorials/tuning.md
      - Scenes:
          - tutorials/scenes/index.md
          - Walls: tutorials/scenes/walls.md
          - Springs, dampers and friction: tutorials/scenes/springs.md
          - Detents, bumps and textures: tutorials/scenes/fields.md
          - A virtual mass: tutorials/scenes/mass.md
  - Hardware:
      - hardware/index.md
      - Quanser HIL: hardware/quanser.md
      - NI-DAQmx: hardware/nidaqmx.md
      - CAN amplifier: hardware/can.md
      - CAN drive simulator: hardware/can-sim.md
      - Simulated device: hardware/sim.md
      - Serial boards (Hapkit): hardware/serial.md
      - Running as a service: hardware/service.md
      - Real time: hardware/realtime.md
      - Safety: hardware/safety.md
  - Reference:
      - Command line: reference/cli.md
      - Configuration keys: reference/configuration.md
      - Python API: reference/api.md
      - Logs: reference/logs.md
      - Storage faults: reference/storage.md
      - How these pages are made: reference/examples.md
      - Output files: reference/outputs.md
  - Method and results:
      - What the method does here: method/results.md
      - Estimators and PC variants: method/estimators.md
      - Device model and identification: method/device-model.md
      - The paper's hardware result: method/paper-hardware.md
      - Architecture: method/architecture.md
      - Benchmarks: method/benchmarks.md
  - Troubleshooting:
      - troubleshooting/index.md
