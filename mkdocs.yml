site_name: bagnold
site_description: Verification and analysis of dense granular chute flows across DEM engines
docs_dir: docs
site_dir: build/site
strict: true
theme: readthedocs
nav:
  - Quickstart: index.md
  - Command line: cli.md
  - Validate my engine in CI: tutorial-validate-engine.md
  - Scene reference: scene.md
  - Contact laws: laws.md
  - Run directory: run-directory.md
  - Import and export: interop.md
  - Studies: studies.md
  - Adapters: adapters.md
  - Reference engine: reference_engine.md
  - Security model: security.md
  - API:
      - Scene: api/scene.md
      - Run directory: api/rundir.md
      - Analysis: api/analysis.md
      - Interop: api/interop.md
      - Reference engine: api/reference_engine.md
      - Adapters: api/adapters.md
      - Check: api/check.md
      - Studies: api/studies.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
markdown_extensions:
  - tables
  - toc:
      permalink: true
validation:
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
