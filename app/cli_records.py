"""The measuring subcommands' result files become result records (``experiments.records``).

Each command below writes its result file into its ``-o`` folder; after it finishes, the file gets
the record envelope: what was measured, the command line, the commit, the machine, the date and
its input files by name and SHA-256. Copy a record into ``results/`` to have the docs quote it
(``spiroflow report`` builds docs/results.md from that folder).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments import records


def code_now(a: argparse.Namespace) -> tuple[str | None, bool] | None:
    """The commit a measuring command starts on (a long run may outlive it); None for the others."""
    return records.commit() if getattr(a, "command", "") in MEASURES else None


MEASURES: dict[str, tuple[str, str, str]] = {
    # command: (result file in -o, record kind, what it measures)
    "coverage": ("coverage.json", "coverage", "The expert demonstrator's reach: one CEM search per uniform target"),
    "eval": ("eval.json", "eval", "A policy's success over uniform targets, one execution per target"),
    "reproduce": ("reproduce.json", "reproduce", "The paper's protocol: train on the band demos, one sample per "
                                                 "R_val target, with the baselines"),
    "study": ("study.json", "study", "A robustness study of a policy, nearest-demo replay and the expert"),
    "basin": ("basin.json", "basin", "The basin of the expert's plans: each replayed under perturbations"),
    "design-sweep": ("sweep.json", "design_sweep", "Arm designs compared by the expert's coverage of R_val"),
    "improve": ("improve.json", "improve", "Rounds of learning from the policy's own verified grasps"),
    "grow": ("grow.json", "grow", "Success against the number of demos: demos added where the policy fails"),
    "verify-rates": ("verify_rates.json", "verify_rates", "Success against the number of verified candidates N"),
    "behind-base": ("behind_base.json", "behind_base", "The expert's failures behind the base searched again, "
                                                       "or the reach of held tension pairs"),
    "post-behind": ("post_behind.json", "post_behind", "Band demos replayed with a post behind the object"),
    "hand-model": ("hand_model.json", "hand_model", "A hand model teleoperates the live app through /api/forces: it "
                                                   "follows the nearest demo's ghost with smooth noise and a lag, in "
                                                   "slow motion, at band targets; Refine on the misses"),
    "displacement-replay": ("displacement_replay.json", "displacement_replay", "Each demo's tendon displacements "
                            "replayed by position-controlled winches, against its force-driven verdict"),
    "preset-check": ("preset_check.json", "preset_check", "A Train-tab preset run as the page runs it, checked "
                                                         "against the policy in use on the same fixed targets"),
}
"""The subcommands that measure something, and the file each leaves in its ``-o`` folder."""

INPUT_FLAGS = ("policy", "flow", "data", "plans", "expert", "coverage", "config", "file")
"""Arguments that name an input file; the record names each by file name and SHA-256."""


def _inputs(a: argparse.Namespace) -> list[Path]:
    from app.cli_args import SHIPPED_FILES, shipped_policy_path

    out = []
    for flag in INPUT_FLAGS:
        v = getattr(a, flag, None)
        if flag == "policy" and isinstance(v, str) and v in SHIPPED_FILES:
            v = shipped_policy_path(v)
        for one in v if isinstance(v, list) else [v]:
            if isinstance(one, str | Path) and Path(one).is_file():
                out.append(Path(one))
    return out


def stamp_output(a: argparse.Namespace, argv: list[str] | None = None,
                 code: tuple[str | None, bool] | None = None) -> Path | None:
    """Turn a measuring command's result file into a record (``argv``: the command line, default
    ``sys.argv``; ``code``: the commit it started on); None for the other commands (or no -o)."""
    spec = MEASURES.get(getattr(a, "command", ""))
    out = getattr(a, "output", None)
    if spec is None or out is None:
        return None
    path = Path(out) / spec[0]
    if not path.is_file():  # e.g. eval without -o writes nothing, improve stopped before its summary
        return None
    return records.stamp_file(path, spec[1], spec[2], _inputs(a), argv, code)
