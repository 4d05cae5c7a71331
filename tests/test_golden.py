"""The evaluation path gives the reference results: a seeded evaluation, a study, expert searches.

The reference file was written by ``python -m tests.golden`` with the execution path from before
the speed-ups (see tests/golden.py), on the CPU it names. On that kind of CPU every number must be
equal. MuJoCo's floating point is not promised across CPUs (libm takes other code paths), so on any
other machine the tests compare what the numbers mean instead: per-trial ``enclosed`` and ``caged``
verdicts may differ on at most :data:`MAX_FLIP_SHARE` of the trials, and every rate must fall inside
the reference's 95 % interval. Nothing is skipped for the CPU.
"""

import json

import numpy as np
import pytest

from data.stats import wilson_interval
from sim import Env
from tests import golden as G

REF = json.loads(G.GOLDEN.read_text())
SAME_MACHINE = REF["machine"] == G.machine()
MAX_FLIP_SHARE = 0.10
"""Share of per-trial verdicts that may differ from the reference on another CPU. A grasp at the edge
of its basin flips on round-off; measured on an AMD EPYC against the Intel Xeon reference
(2026-12-18): 0 of 40 evaluation, 36 study, 3 expert-plan and 3 expert-search verdicts differed,
while the continuous metrics differed in their last digits."""


def agree(got: list[dict], ref: list[dict], what: str, keys: tuple[str, ...] = ("enclosed", "caged")) -> None:
    """Equal on the reference's CPU; elsewhere the same targets, few verdict flips, rates in interval."""
    if SAME_MACHINE:
        assert got == ref, what
        return
    assert len(got) == len(ref), what
    for a, b in zip(got, ref, strict=True):
        assert np.allclose(a["target"], b["target"], atol=1e-12), what  # seeded draws do not depend on the CPU
    for key in keys:
        flips = sum(bool(a[key]) != bool(b[key]) for a, b in zip(got, ref, strict=True))
        assert flips <= MAX_FLIP_SHARE * len(ref), f"{what}: {flips} of {len(ref)} '{key}' verdicts differ"
        lo, hi = wilson_interval(sum(bool(b[key]) for b in ref), len(ref))
        rate = sum(bool(a[key]) for a in got) / len(got)
        assert lo <= rate <= hi, f"{what}: '{key}' rate {rate:.3f} outside the reference's interval {lo:.3f}..{hi:.3f}"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("golden")


@pytest.fixture(scope="module")
def nearest(work):
    return G.nearest_policy(work)


def test_seeded_evaluation_matches_the_reference(nearest):
    got = G.golden_eval(nearest)
    agree(got, REF["eval"], "evaluation")
    if SAME_MACHINE:
        return
    # What holds by construction on any CPU: the batched evaluation equals the single-Env path, exactly.
    s = nearest.sample(np.array([t["target"] for t in got]))
    env = Env(nearest.sim_config)
    for i, t in enumerate(got):
        env.reset(target=tuple(t["target"]))
        ref = env.execute(s.curve(i, nearest.f_max_n), float(s.durations[i])).to_dict()
        assert {k: t[k] for k in ref} == ref


def test_evaluation_without_the_cage_test_agrees_on_everything_else(nearest):
    got = G.golden_eval(nearest, check_cage=False)
    full = REF["eval"] if SAME_MACHINE else G.golden_eval(nearest)
    for a, b in zip(got, full, strict=True):
        assert a["caged"] is False and a["max_slip_m"] is None
        assert {k: v for k, v in a.items() if k not in ("caged", "max_slip_m")} == \
               {k: v for k, v in b.items() if k not in ("caged", "max_slip_m")}


def test_study_matches_the_reference(nearest, work):
    expert_file = G.study_expert_file(work)
    agree(json.loads(expert_file.read_text())["trials"], REF["study_expert"], "the study's expert plans")
    got = G.golden_study(nearest, work, expert_file)
    assert sorted(got) == sorted(REF["study"])
    for name in got:
        assert [t["condition"] for t in got[name]] == [t["condition"] for t in REF["study"][name]]
        agree(got[name], REF["study"][name], f"study {name}")


def test_expert_searches_match_the_reference():
    got = G.golden_expert()
    if SAME_MACHINE:
        assert got == REF["expert"]
        return
    for kind in REF["expert"]:
        agree([{"target": g["target"], **g["result"]} for g in got[kind]],
              [{"target": r["target"], **r["result"]} for r in REF["expert"][kind]], f"expert {kind}")
