site_name: kneepipe
site_description: From MRI bone meshes and biplanar EOS outlines to knee-model evaluation tables
docs_dir: docs
strict: true
theme:
  name: readthedocs
nav:
  - Home: index.md
  - Install: install.md
  - Tutorial: tutorial.md
  - Commands: cli.md
  - study.yaml: config.md
  - File formats: formats.md
  - Conventions: conventions.md
  - Method: method.md
  - Quality control: qc.md
  - Reproducible numbers: numerics.md
  - Validation: validation.md
  - Gait calibration study: gait.md
  - Pedaling knee-model study: pedal.md
  - Export to OpenSim: export.md
  - Benchmark results: results/benchmarks.md
  - Cohort results: results/cohort.md
  - Python API: api.md
  - Contributing: contributing.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
markdown_extensions:
  - tables
  - toc:
      permalink: true
validation:
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
