"""What only the chapters use: the text a chapter generates from its runs.

Each module holds one chapter's readings, as functions of the tables the
chapter computes, so that the chapter's visible code stays about the method and
every sentence it prints is tested (``tests/test_chapters_*.py``).
"""
