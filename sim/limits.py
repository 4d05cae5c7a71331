"""Names, defaults and limits that every layer shares (the CLI, the API's request models, the page, the library).

Torch-free and import-free so the CLI parser and the web request models can use them without
loading the policy package.
"""

from __future__ import annotations

MAX_VERIFY = 100
"""Most candidate sequences checked in simulation per grasp (100 rollouts ≈ 5 s on 2 cores)."""
PAGE_VERIFY = 32
"""The page's default: a verified click (32 candidates) returns in a few seconds on 2 cores."""
