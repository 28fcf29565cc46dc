"""What only the book uses: figures, animations, the eta sliders, the Fidelity
notes' measured departures, the mixed-version checks, the trusted reference
implementations, and the text a chapter generates from its runs.

The chapter modules (``identical``, ``heterogeneous``, ``demonstrations``) each
hold one chapter's readings, as functions of the tables the chapter computes,
so that the chapter's visible code stays about the method and every sentence it
prints is tested (``tests/test_chapters_*.py``).
"""
