site_name: reach-contingency
site_description: Time-to-learn reachability analysis of robot models of humans that adapt online, and a contingency-planning driving simulator built on it.
docs_dir: docs
site_dir: site
strict: true
theme:
  name: mkdocs
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
nav:
  - Home: index.md
  - reach:
      - Concepts and API: reach.md
      - The intersection analysis: intersection.md
      - The other analyses: analyses.md
      - Three-way intent: three-way.md
  - Driving simulator:
      - Episodes, planners, tables: driving.md
      - Certified safety (set predictions): safety.md
      - Humans the model did not assume: humans.md
      - Plug-ins: plugins.md
      - Gymnasium environment: gym.md
      - Several humans: several-humans.md
  - The paper's Table I: paper-table.md
  - Performance: performance.md
  - Costs and caches: costs.md
  - Architecture: architecture.md
  - Bad input and processes: bad-input.md
  - Reference set-up: reference.md
validation:
  links:
    anchors: warn
