# The piloc documentation site: `mkdocs build --strict` (offline) or `mkdocs serve`.
site_name: piloc
site_description: Batched multi-agent search and rescue worlds for PILOC research
# Plain .html files with relative links: the built site also works opened from disk.
use_directory_urls: false
docs_dir: docs
# Not pages: the build hooks.
exclude_docs: |
  hooks/
strict: true

theme:
  name: material
  # No Google Fonts: the site builds and renders offline.
  font: false
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy

# Included into the front page by pymdownx.snippets, not a page of its own.
exclude_docs: |
  assets/headline-table.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  # The front page's table is a file piloc docs-figures writes (docs/assets/headline-table.md).
  - pymdownx.snippets:
      base_path: ["docs/assets"]
      check_paths: true

hooks:
  # Sphinx roles in docstrings (:class:`...`) become links.
  - docs/hooks/sphinx_roles.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # Static analysis of the source (griffe): nothing is imported, no inventories fetched.
          paths: ["."]
          options:
            extensions:
              # Blank lines above docstring sections, so that "Returns:" after "Args:" renders as a section.
              - docs/hooks/griffe_sections.py
            docstring_style: google
            docstring_options:
              # Types live in the signatures, not repeated in the docstrings.
              warn_missing_types: false
              # A "Returns:" section is one description in prose, wrapped over lines.
              returns_multiple_items: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Tutorials:
      - tutorials/index.md
      - 1. Quickstart: tutorials/01-quickstart.md
      - 2. Ablations from configs: tutorials/02-ablations.md
      - 3. A third-party comm plugin: tutorials/03-comm-plugin.md
      - 4. A reward term and a fallback planner: tutorials/04-reward-and-planner.md
      - 5. Training on the CPU: tutorials/05-training.md
      - 6. PettingZoo from another library: tutorials/06-pettingzoo.md
  - How-to guides:
      - Configs and ablations: how-to/configs.md
      - Writing plugins: how-to/plugins.md
      - Using a third-party plugin: how-to/third-party-plugins.md
      - Training on a CPU: how-to/train.md
      - Off-policy baselines (QMIX, MASAC): how-to/offpolicy.md
      - Evaluating and the paper's experiments: how-to/evaluate.md
      - Using piloc from TorchRL: how-to/torchrl.md
      - Sweeps and clusters (Ray): how-to/sweeps.md
  - Reference:
      - Plugin hooks: reference/hooks.md
      - API:
          - piloc.env.batched: reference/api/env.md
          - piloc.env.build: reference/api/build.md
          - piloc.env.goal_hint: reference/api/env-goal_hint.md
          - piloc.env.pettingzoo: reference/api/pettingzoo_env.md
          - piloc.env.torchrl_env: reference/api/env-torchrl.md
          - piloc.config: reference/api/config.md
          - piloc.validation: reference/api/validation.md
          - piloc.contract.api: reference/api/plugin_api.md
          - piloc.contract.hookspecs: reference/api/hookspecs.md
          - piloc.contract.manager: reference/api/contract-manager.md
          - piloc.contract.checks: reference/api/contract-checks.md
          - piloc.sim.simulator: reference/api/sim-simulator.md
          - piloc.sim.reward: reference/api/sim-reward.md
          - piloc.sim.search: reference/api/sim-search.md
          - piloc.sim.config: reference/api/sim-config.md
          - piloc.sim.grids: reference/api/sim-grids.md
          - piloc.sim.hashing: reference/api/sim-hashing.md
          - piloc.sim.launch: reference/api/sim-launch.md
          - piloc.sim.backend: reference/api/sim-backend.md
          - piloc.maps: reference/api/maps.md
          - piloc.maps.difficulty: reference/api/maps-difficulty.md
          - piloc.eval.metrics: reference/api/eval-metrics.md
          - piloc.eval.config: reference/api/eval-config.md
          - piloc.eval.policies: reference/api/eval-policies.md
          - piloc.eval.runner: reference/api/eval-runner.md
          - piloc.eval.frontier: reference/api/eval-frontier.md
          - piloc.eval.paired: reference/api/eval-paired.md
          - piloc.train.config: reference/api/train-config.md
          - piloc.train.models: reference/api/train-models.md
          - piloc.train.egocentric: reference/api/train-egocentric.md
          - piloc.train.features: reference/api/train-features.md
          - piloc.train.view_kernels: reference/api/train-view_kernels.md
          - piloc.train.plan_hint: reference/api/train-plan_hint.md
          - piloc.train.validation: reference/api/train-validation.md
          - piloc.train.failure_replay: reference/api/train-failure_replay.md
          - piloc.train.imitation: reference/api/train-imitation.md
          - piloc.train.warm_start: reference/api/train-warm_start.md
          - piloc.train.policy: reference/api/train-policy.md
          - piloc.train.checkpoints: reference/api/train-checkpoints.md
          - piloc.train.loop: reference/api/train-loop.md
          - piloc.train.ship: reference/api/train-ship.md
          - piloc.train.quality: reference/api/train-quality.md
          - piloc.train.offpolicy: reference/api/train-offpolicy.md
          - piloc.train.replay: reference/api/train-replay.md
          - piloc.train.qmix: reference/api/train-qmix.md
          - piloc.train.masac: reference/api/train-masac.md
          - piloc.studies.shipped: reference/api/studies-shipped.md
          - piloc.studies.sweep: reference/api/studies-sweep.md
          - piloc.studies.ray_cluster: reference/api/studies-ray_cluster.md
          - piloc.pictures.annotate: reference/api/pictures-annotate.md
  - Explanation:
      - Architecture: explanation/architecture.md
      - The environment contract: explanation/environment.md
      - Plugin call order: explanation/plugin-call-order.md
      - Determinism and seeding: explanation/determinism.md
      - Performance: explanation/performance.md
