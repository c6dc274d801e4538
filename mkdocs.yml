# The documentation site: `make docs` checks the generated reference pages and builds it with
# `mkdocs build --strict` (every warning, e.g. a broken link or anchor, is an error); .ci/run
# runs it. The pages are plain Markdown and read the same on GitHub.
site_name: slung
site_description: Slung-load transportation with a single quadrotor, flown through MAVSDK offboard
docs_dir: docs
site_dir: site
use_directory_urls: false   # the built site opens from disk (file://) as well as from a server

theme:
  name: material
  font: false               # no web fonts fetched: the site reads the same offline (a lab's network)
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      use_pygments: true
  - pymdownx.inlinehilite

plugins:
  - search

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

# the measurement records the pages are generated from
exclude_docs: |
  measurements/data/

not_in_nav: |
  systemd/*

nav:
  - Home: index.md
  - Lab set-up: lab-setup.md
  - Operator guide: operator-guide.md
  - Missions and configuration reference: reference/configuration.md
  - CLI reference: reference/cli.md
  - Flight logs:
      - Reading a flight log: flight-logs.md
      - Log channels: reference/log-channels.md
  - The bench: bench.md
  - Fault campaign and Monte Carlo: campaigns.md
  - Design:
      - Architecture, controller and estimator: design.md
      - Disturbances beyond b: disturbances.md
  - Measurements:
      - Overview: measurements/index.md
      - Closed-loop speed: measurements/closed-loop.md
      - Kernels: measurements/kernels.md
      - The real-time bench: measurements/bench.md
      - Fault campaign: measurements/faults.md
      - Monte Carlo and vehicle campaigns: measurements/montecarlo.md
      - Soak: measurements/soak.md
      - Simulated-time runs: measurements/simulated-time.md
      - Test runs: measurements/test-runs.md
  - PX4 in the loop (simulator interface): px4-hil.md
