# The documentation site: `.venv/bin/mkdocs serve` while writing, `.venv/bin/mkdocs build --strict`
# to build it into site/ (tests/test_docs.py builds it strict: a broken link, a page missing
# from the nav or a docstring the API reference cannot read fails the tests).
site_name: suspension-hil
site_description: An open soft-HiL rig for active vehicle suspension over CAN
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: google
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - The paper reproduced: paper.md
  - Design: design.md
  - The CAN link: can-link.md
  - The rig: rig.md
  - What a run's outcome says: outcome.md
  - An open rig: open-rig.md
  - Your plant and your bus: fmu.md
  - Add a control law: add-a-control-law.md
  - Campaigns: campaigns.md
  - Road preview: preview.md
  - Rerun traces: rerun.md
  - Benchmarks: benchmarks.md
  - API reference: api.md
  - Generated reports:
      - Reproduction report: reproduction/report.md
      - Benchmark suite: bench/bench.md
      - A node's step, compiled against the objects: bench/steps/steps.md
      - Rig beside the floor: bench/rig/rig_bench.md
      - Rig, idle modes: bench/rig_idle/rig_bench.md
      - Rig with SecOC: bench/rig_secoc/rig_bench.md
      - FMU calls keeping the GIL: bench/rig_gil/rig_bench.md
      - FMU calls keeping the GIL, before: bench/rig_gil/before/rig_bench.md
      - Rig with the compiled step: bench/rig_kernel/rig_bench.md
      - Rig with the compiled step, before: bench/rig_kernel/before/rig_bench.md
      - Rig with the FMU plant's three calls: bench/rig_fmu/rig_bench.md
      - Robustness campaign: robustness/summary.md
      - Preview, held-out seeds: preview_heldout/summary.md
      - Preview robustness: preview_robustness/summary.md
