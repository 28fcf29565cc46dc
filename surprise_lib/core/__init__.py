"""The bottom layer: configuration as checked data, argument checks, seeding,
and the per-seed statistics every reading rests on. It imports nothing of the
library's.
"""
