# Table of contents (Jupyter Book 1, jb-book format). Paths are relative to the
# repository root, which is the book's source root.
format: jb-book
root: book/intro
parts:
  - caption: Results first
    chapters:
      - file: notebooks/00_reproduction_report
  - caption: Chapters
    numbered: true
    chapters:
      - file: notebooks/01_sparse_rewards
      - file: notebooks/02_dynamics
      - file: notebooks/03_surprise
      - file: notebooks/04_trpo
      - file: notebooks/05_exploring_by_surprise
      - file: notebooks/06_behaviour_cloning
      - file: notebooks/07_balancing_teacher
      - file: notebooks/08_identical_agents
      - file: notebooks/09_heterogeneous_students
      - file: notebooks/10_what_the_teacher_shows
      - file: notebooks/11_weighing_surprises
      - file: notebooks/12_scaling_out
      # Each further chapter is one line here, in the order of the chapter plan
      # (book/intro.md).
  - caption: Appendix
    chapters:
      - file: book/provenance
      - file: book/fidelity
      - file: book/reproducing
      - file: book/references
