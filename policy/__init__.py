"""Rectified-flow policy: DiT network, flow loss and sampler, baselines, training, evaluation, studies.

Shape comments use B batch, N action steps (80), C action channels (2 forces + duration).
"""
