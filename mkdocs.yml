site_name: purkinfer
site_description: Cardiac digital twins of the ventricular activation sequence
docs_dir: docs
site_dir: build/site            # build/ is git-ignored
strict: true
exclude_docs: |
  griffe_purkinfer.py
validation:                     # under strict, any of these fails the build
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
    - search.suggest
  palette:
    - scheme: default
      toggle: {icon: material/weather-night, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/weather-sunny, name: Light mode}

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # the project's docstrings: Google-style sections (Args, Returns, Attributes), units
            # and shapes in the text rather than in annotations
            docstring_style: google
            docstring_options:
              warn_missing_types: false
              # grouped parameters ("a, b: ...") are checked against the signature by the
              # extension below, name by name
              warn_unknown_params: false
            docstring_section_style: table
            extensions:
              - docs/griffe_purkinfer.py
            show_submodules: true
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_object_full_path: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Subjects, geometry, your own heart and ECG: guides/geometry.md
      - "Forward model: Eikonal and pseudo-ECG": guides/forward.md
      - Discrepancies: guides/discrepancies.md
      - Inference and samplers: guides/inference.md
      - Conduction system and full network: guides/conduction.md
      - Monodomain: guides/monodomain.md
      - The digital twin: guides/twin.md
      - Cohorts on Dask and Slurm: guides/cohorts.md
      - The run report in the browser: guides/report.md
      - Killed runs, full disks and SIGTERM: guides/reliability.md
      - Uncertainty and model choice: guides/uncertainty.md
      - Conduction disease: guides/disease.md
      - "Virtual patients: synthesize and score": guides/virtual-patients.md
  - Validation:
      - validation/index.md
      - "Real data: DTI004": validation/dti004.md
      - Synthetic known truth: validation/synthetic.md
      - Translation bench: validation/translation.md
      - Benchmarks and references: validation/benchmarks.md
      - Purkinje–muscle junctions: validation/pmj.md
  - Design: design.md
  - Changelog: changelog.md
  - API reference:
      - reference/index.md
      - Base modules: reference/base.md
      - purkinfer.signals: reference/signals.md
      - purkinfer.geometry: reference/geometry.md
      - purkinfer.conduction: reference/conduction.md
      - purkinfer.forward: reference/forward.md
      - purkinfer.discrepancy: reference/discrepancy.md
      - purkinfer.infer: reference/infer.md
      - purkinfer.monodomain: reference/monodomain.md
      - purkinfer.subjects: reference/subjects.md
      - purkinfer.pipeline: reference/pipeline.md
