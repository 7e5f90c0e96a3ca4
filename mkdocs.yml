# The documentation site: mkdocs build --strict (CI) or mkdocs serve. Offline: the theme, the
# search index and the API pages (read from the sources by mkdocstrings) need no network.
site_name: mfsim
site_description: Stable multi-fluid particle simulation with consistent interface meshes
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
  navigation_depth: 3
nav:
  - Home: index.md
  - Using mfsim:
      - Running scenes: usage.md
      - Scene file reference: scene.md
      - Mesh obstacles: obstacles.md
      - Choosing parameters: parameters.md
      - Time steps: time_steps.md
      - Emitters: emitters.md
      - Frame files (HDF5): hdf5.md
      - Interface meshes: extraction.md
      - Errors and exit codes: errors.md
      - Parameter sweeps: sweeps.md
  - Method:
      - Equations: method.md
      - The SPH baseline: sph.md
  - Results:
      - Validation: validation.md
      - Surface tension: surface_tension.md
      - Performance: performance.md
      - Vector code paths: simd.md
      - Stability of the two orders: order_stability.md
      - Speed against error: speed_vs_error.md
      - Unstable stratification: stratification.md
      - "Layering at small density differences": layering.md
      - Walls: walls.md
      - SPlisHSPlasH next to mfsim: peer_splishsplash.md
      - "Extraction: speed, and against marching cubes": extract.md
  - API reference: api.md
  - Development: development.md
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
not_in_nav: |
  speed_vs_error_table.md
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_root_heading: true
            show_source: false
            members_order: source
            heading_level: 2
