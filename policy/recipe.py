"""The shipped policy's training recipe, as data (``make policy`` trains it; the page offers it as a preset).

Kept apart from :mod:`policy.train` so that reading it loads no torch.
"""

from __future__ import annotations

SHIPPED_RECIPE: dict[str, str] = {"model": "light", "patch": "4", "lr": "1e-3", "iters": "20000", "seed": "0"}
"""The shipped recipe (the comparison behind it is in docs/policy.md and docs/grasping.md)."""
SHIPPED_CHECKPOINT = "last"
"""Which checkpoint ships. ``last``, because the validation MSE of a dozen held-out demos picks the
wrong one: on the grown dataset it is lowest at step 4500, while the last weights of longer runs grasp
far more (band 63.0 % at 4500, 74.0 % at 6000, 85.0 % at 20 000, 84.5 % at 30 000; docs/grasping.md,
"Training budget")."""
