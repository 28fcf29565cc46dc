"""Many runs: sweeps and pre-registered plans, the runner and its backends,
self-describing result folders, and re-making a committed run.
"""
