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
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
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
  - Hardware:
      - hardware/index.md
      - Quanser HIL: hardware/quanser.md
      - NI-DAQmx: hardware/nidaqmx.md
      - CAN amplifier: hardware/can.md
      - CAN drive simulator: hardware/can-sim.md
      - Running as a service: hardware/service.md
      - Real time: hardware/realtime.md
      - Safety: hardware/safety.md
  - Reference:
      - Logs: reference/logs.md
  - Method and results:
      - What the method does here: method/results.md
      - Estimators and PC variants: method/estimators.md
      - Device model and identification: method/device-model.md
      - Architecture: method/architecture.md
      - Benchmarks: method/benchmarks.md
