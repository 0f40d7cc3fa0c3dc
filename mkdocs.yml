site_name: swarm-dt-sitl
site_description: MAVLink drone-swarm SITL stack for digital-twin-assisted PSO swarm navigation
docs_dir: docs
site_dir: logs/site
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Missions: missions.md
  - Radio channel and PER map: radio.md
  - Batch engine, study and figures: study.md
  - SITL stack: sitl.md
  - Reviewing a run (Rerun, report): review.md
  - Simulated vehicles: vehicles.md
  - Link emulator: link-emulator.md
  - Beyond one machine: distributed.md
  - Drop-in endpoint and signing: drop-in.md
  - Faults, attacks and bad input: faults.md
  - Performance: performance.md
  - Tests, benchmarks, environment: testing.md
  - Architecture: ARCHITECTURE.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - fenced_code
