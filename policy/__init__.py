"""Rectified-flow policy: DiT network, flow loss and sampler, baselines, training (issue 4).

Dimension letters: B batch, To observation steps, Ta action steps, Da action dimension.
"""
