# The documentation site: `mkdocs build --strict -f docs/mkdocs.yml` (CI), or
# `mkdocs serve -f docs/mkdocs.yml` while writing. Pages are in docs/pages/; the
# reference tables are rendered from the code by docs/hooks/reference.py.
site_name: mpm-monitor
site_description: Model-plant mismatch detection and model update for plants under MPC
docs_dir: pages
site_dir: site
strict: true
use_directory_urls: false

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

hooks:
  - hooks/reference.py

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Your first day: first-day.md
  - Guides:
      - Connect your plant: connect-your-plant.md
      - The live service: live-service.md
      - Reviewing in Rerun: review.md
      - Deployment and trust: deployment.md
      - The trust model: trust-model.md
      - The store and its faults: store-and-faults.md
      - Writing a plugin: plugin-guide.md
  - Methods:
      - Detection and re-identification: detection.md
      - The detection engine: detection-engine.md
      - Evidence over time: evidence.md
      - The plant and the controller: plant-and-controller.md
      - The nonlinear circuit plant: circuit.md
      - Excitation plans: plans.md
  - Reference:
      - Configuration and scenarios: reference.md
      - Streams and payloads: streams.md
      - Benchmarks: benchmarks.md
  - Project:
      - Architecture: architecture.md
      - Design notes: design-notes.md
