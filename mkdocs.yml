# The documentation site: the user guide (docs/*.md), the examples and an API reference
# generated from the docstrings (mkdocstrings). Build: `mkdocs build --strict --site-dir /tmp/site`
# (tests/test_docs_site.py does so); preview: `mkdocs serve`. Needs the `docs` extra.
site_name: pneuservo
site_description: Adaptive control of pneumatic servo actuators with spool-valve deadband compensation
repo_url: https://github.com/pneuservo/pneuservo
repo_name: pneuservo/pneuservo
edit_uri: ""
docs_dir: docs
# the built site is never committed (.gitignore: site/)
site_dir: site
strict: true
exclude_docs: |
  _mkdocs/

theme:
  name: readthedocs
  navigation_depth: 3
extra_css:
  - stylesheets/site.css

extra:
  repo_branch: main   # the branch that links to repository files point at (docs/_mkdocs/hooks.py)

hooks:
  - docs/_mkdocs/hooks.py

# a link to a page or an image that does not exist fails the strict build; links to repository
# files outside docs/ become repository URLs in the hook above, so they are not checked here
validation:
  omitted_files: warn
  absolute_links: info
  unrecognized_links: warn
  anchors: warn
  not_found: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
      # GitHub's heading anchors, which the pages' in-page links use
      slugify: !!python/object/apply:pymdownx.slugs.slugify
        kwds:
          case: lower
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            docstring_options:
              # docstrings name their units and ranges in prose; a missing type is no error
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
            extensions:
              - docs/_mkdocs/sphinx_roles.py:SphinxRoles

nav:
  - Home: index.md
  - User guide:
      - Architecture: architecture.md
      - The plant model: plant.md
      - The controller: controller.md
      - Identification: identify.md
      - Tuning: tuning.md
      - Real-time runtime: realtime.md
      - FMI (Simulink, Modelica): fmi.md
      - HIL protocol: protocol.md
      - Live view: view.md
      - Performance: performance.md
  - Examples: examples.md
  - API reference:
      - api/index.md
      - pneuservo.control: api/control.md
      - pneuservo.plant: api/plant.md
      - pneuservo.sim: api/sim.md
      - pneuservo.rt: api/rt.md
      - pneuservo.tuning: api/tuning.md
      - pneuservo.identify: api/identify.md
  - Changelog: changelog.md
