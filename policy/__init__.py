"""The learned planner: demos as action tensors (``actions``), the DiT velocity network (``dit``), the
rectified-flow loss and Euler sampler (``flow``), regression baselines (``baselines``), training
(``train``), the loadable checkpoint (``policy``), evaluation (``evaluate``) and grasps verified in
simulation (``verify``).

Shape comments use B batch, N action steps (80), C action channels (2 forces + duration), M targets.
"""
