"""The shipped policy's training recipe, as data (``make policy`` trains it; the page offers it as a preset).

Kept apart from :mod:`policy.train` so that reading it loads no torch.
"""

from __future__ import annotations

SHIPPED_RECIPE: dict[str, str] = {"model": "light", "patch": "4", "lr": "1e-3", "iters": "20000", "seed": "0"}
"""The shipped recipe's training from scratch (the comparison behind it is in docs/policy.md and
docs/grasping.md)."""
SHIPPED_CHECKPOINT = "last"
"""Which checkpoint ships. ``last``, because the validation MSE of a dozen held-out demos picks the
wrong one: on the grown dataset it is lowest at step 4500, while the last weights of longer runs grasp
far more (band 63.0 % at 4500, 74.0 % at 6000, 85.0 % at 20 000, 84.5 % at 30 000; docs/grasping.md,
"Training budget")."""
SHIPPED_IMPROVE: dict[str, str] = {"rounds": "1", "targets": "200", "verify": "32", "keep": "1", "iters": "2000",
                                   "lr": "1e-4", "seed": "0"}
"""After that training, rounds of learning from its own verified grasps (``spiroflow improve``): each
round keeps the best verified of 32 candidates at 200 fresh targets and fine-tunes 2000 steps at a
gentle learning rate (at 1e-3 the rounds gained nothing; docs/grasping.md, "The curve from the
shipped 120-demo dataset"). One round ships: it beat the trained weights over 1000 R_val targets at
seeds 0 and 1 and at the fresh confirmation seed 2, with the band not worse, where rounds 2 and 3 each
lost one of those sets (docs/grasping.md, "The shipped policy"). ``rounds`` = 0 ships the trained
weights as they are."""
