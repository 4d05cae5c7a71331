"""The evaluation path gives today's results exactly: a seeded evaluation, a study, expert searches.

The reference file was written by ``python -m tests.golden`` with the execution path from before
the speed-ups (see tests/golden.py). Exact numbers hold on one kind of CPU; elsewhere the
evaluation is checked against the single-``Env`` path instead (and the rest is skipped).
"""

import json

import numpy as np
import pytest

from sim import Env
from tests import golden as G

REF = json.loads(G.GOLDEN.read_text())
SAME_MACHINE = REF["machine"] == G.machine()
exact = pytest.mark.skipif(not SAME_MACHINE, reason=f"golden results come from {REF['machine']}; "
                                                    "regenerate with `python -m tests.golden` on this machine")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("golden")


@pytest.fixture(scope="module")
def nearest(work):
    return G.nearest_policy(work)


def test_seeded_evaluation_is_unchanged(nearest):
    got = G.golden_eval(nearest)
    if SAME_MACHINE:
        assert got == REF["eval"]
        return
    # Another CPU: the batched evaluation must still equal the single-Env path, trial by trial.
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


@exact
def test_study_is_unchanged(nearest, work):
    expert_file = G.study_expert_file(work)
    assert json.loads(expert_file.read_text())["trials"] == REF["study_expert"]
    assert G.golden_study(nearest, work, expert_file) == REF["study"]


@exact
def test_expert_searches_are_unchanged():
    assert G.golden_expert() == REF["expert"]
