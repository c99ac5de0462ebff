# The docs site: `pip install -e '.[docs]' && mkdocs build --strict` (.ci/run does this).
site_name: lfdlog
site_description: Entropy-guided robot teaching by demonstration, with an immutable, auditable session log.
docs_dir: docs
strict: true
theme:
  name: material
  font: false  # no Google Fonts request at build or view time: the build needs no network
  features:
    - navigation.sections
    - toc.follow
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
plugins:
  - search
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Layout: layout.md
  - Sessions:
      - Record, audit, replay, re-score: sessions.md
      - Session files (audit rule, schemas, exports): session-format.md
      - Looking at sessions: viewer.md
      - ROS 2 bags out and in: rosbag2.md
  - The learner:
      - TP-GMM and its fits: learner.md
      - "The second learner: ProMP": promp.md
      - Tasks and demonstration sources: tasks.md
      - Entropy and guidance: guidance.md
  - The experiment: experiment.md
  - Studies: studies.md
  - Sweeps: sweeps.md
  - Live and the headset:
      - Live over Zenoh: live.md
      - The headset page: headset.md
      - "Robots: the point robot and the LBR iiwa 14": robots.md
      - A ROS 2 lab on the same Zenoh network: ros2.md
  - Speed: speed.md
  - Results (dated):
      - Findings by date: results.md
      - 2026-12-22 Tasks x learners x rules: results/2026-12-22-learners.md
      - 2026-12-21 Replicates that are replicates: results/2026-12-21-replicates.md
      - 2026-12-21 A simulated study that can fail: results/2026-12-21-simulated-study.md
