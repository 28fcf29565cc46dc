"""Networks, dynamics models, the two surprises and the updates: TRPO, PPO, the
value fit and behaviour cloning, each written once over a leading member axis.
"""
