"""Names, defaults and limits that every layer shares (the CLI, the API's request models, the page, the library).

Torch-free and import-free so the CLI parser and the web request models can use them without
loading the policy package. Each is defined here once; a layer that checks a value imports its
bound from here, so the CLI, the API and the page refuse the same things.
"""

from __future__ import annotations

# -- names ---------------------------------------------------------------------------------------
MODELS = ("light", "paper", "mlp", "cnn", "transformer", "nearest", "basin")
"""What ``spiroflow train --model`` and the page's Model dropdown accept: the two rectified-flow DiT
sizes, three regression baselines, nearest-demo replay, and replay with measured basins."""
LR_SCHEDULES = ("constant", "cosine")
"""Learning-rate schedules of a training run (policy.train.learning_rate)."""
DEVICES = ("cpu", "auto", "cuda")
"""Where networks run (policy/device.py): the CPU (the default), a GPU when torch sees one, or CUDA."""
STUDIES = ("size", "shape", "timescale", "friction", "obstacles", "distribution")
"""The robustness studies of the paper (``spiroflow study NAME``)."""
BACKENDS = ("local", "ray")
"""Where batched rollouts run: threads in this process, or a Ray cluster."""
EXECUTORS = ("open", "contact")
"""How a sequence is played: open loop (the paper's protocol) or with its wrap timed by sensed contact."""
DEFAULT_OBJECT = "cylinder:0.03"
"""The paper's object, as ``--object`` writes it: a 30 mm cylinder."""

# -- training (``spiroflow train`` and ``TrainConfig``; the paper: Adam 1e-4, 50 k steps on a GPU) ---
TRAIN_ITERS = 3000
"""Default optimiser steps of ``spiroflow train`` (a 2-core CPU budget, not the paper's 50 k)."""
TRAIN_BATCH = 64
"""Sequences per optimiser step."""
TRAIN_LR = 1e-4
"""The paper's Adam learning rate."""
TRAIN_VAL_EVERY = 250
"""Validate and checkpoint every this many steps."""

# -- training from the page and the API ---------------------------------------------------------
APP_ITERS = 300
"""The page's and the API's default optimiser steps (a couple of minutes of light DiT on 2 cores)."""
APP_LR = 1e-3
"""The page's Adam step: the paper's 1e-4 is for 50 k GPU steps; a short CPU run needs 1e-3."""
APP_PATCH = 4
"""The page's DiT temporal patch (timesteps per token): the measured best on the band data."""
MAX_ITERS = 1_000_000
"""Most optimiser steps one training request may ask for (CLI, API and page alike)."""

# -- sampling and execution ---------------------------------------------------------------------
MAX_NOISE_SCALE = 2.0
"""Largest std of the flow's starting noise (1 = the trained distribution)."""
TIME_SCALE_RANGE = (0.05, 20.0)
"""Allowed s in "play the sequence over s·T"."""
LIVE_SPEED_RANGE = (0.1, 1.0)
"""Speeds of the page's live arm a person may choose [sim s per wall s]: slow motion for
teleoperation down to 0.1×, never faster than real time."""
MAX_TARGETS = 100_000
"""Most targets (or demos) one command evaluates or makes."""
MAX_VERIFY = 100
"""Most candidate sequences checked in simulation per grasp (100 rollouts ≈ 5 s on 2 cores)."""
VERIFY_RATE_NS = (1, 2, 4, 8, 16, 32, 64, 100)
"""The candidate counts N that ``spiroflow verify-rates`` gives the success of (up to ``MAX_VERIFY``)."""
PAGE_VERIFY = 32
"""The page's default: a verified click (32 candidates) returns in a few seconds on 2 cores."""

DESIGN_PARAMS: dict[str, tuple[str, float, float]] = {
    "a_m": ("spiral: scale a of r = a·e^(bθ) [m]", 0.003, 0.008),
    "b": ("spiral: growth rate b [1/rad]", 0.10, 0.25),
    "dtheta_deg": ("spiral: angle Δθ spanned by one unit [deg] (bend limit Δθ − 1°)", 20.0, 40.0),
    "k_base_nm": ("stiffness of the base joint [N·m/rad]", 0.05, 2.0),
    "k_taper_exp": ("stiffness taper exponent p (k ∝ s^p toward the tip)", 1.0, 4.0),
    "f_max_n": ("largest tendon tension [N]", 5.0, 25.0),
    "tendon_friction": ("capstan friction μ of the cables [1/rad]", 0.0, 1.0),
}
"""name → (meaning with units, lowest, highest): what a sweep may change, and within which range."""
