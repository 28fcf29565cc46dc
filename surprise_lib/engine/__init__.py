"""One run, or many as one batch: a run's configuration, the learners, the
batched sampler, the members of a batch and the one epoch loop.
"""
