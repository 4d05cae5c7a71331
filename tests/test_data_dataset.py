"""The HDF5 dataset on real files: round trip, robomimic compatibility, edits, validation, crash safety."""

import hashlib
import importlib.util
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

from data import dataset as D
from data import schema
from data.demo import Demo, DemoError, record_demo
from sim import RampSchedule, SimConfig
from tests.hostile import HOSTILE, craft


@pytest.fixture(scope="module")
def demos() -> list[Demo]:
    """Three short real recordings at different targets (ramps, 0.6–1.0 s)."""
    out = []
    for target, rows in [
        ((-0.144, 0.317), [(0.6, 2.0, 0.5)]),
        ((0.2, 0.2), [(0.4, 0.0, 3.0), (0.4, 1.0, 5.0)]),
        ((-0.2, 0.05), [(1.0, 4.0, 4.0)]),
    ]:
        s = RampSchedule.of(rows)
        d, _ = record_demo(s, s.duration, target, source="expert", seed=3)
        out.append(d)
    return out


@pytest.fixture()
def h5(tmp_path, demos) -> Path:
    p = tmp_path / "demos.h5"
    D.create(p, SimConfig(), demos, valid_names=["demo_2"])
    return p


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_round_trip_keeps_every_field(h5, demos):
    ds = D.read(h5)
    assert ds.names == ["demo_0", "demo_1", "demo_2"] and ds.cfg == SimConfig()
    assert ds.masks == {"train": ("demo_0", "demo_1"), "valid": ("demo_2",)}
    for a, b in zip(demos, ds.demos, strict=True):
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_allclose(a.forces, b.forces, atol=1e-5)  # float32 on disk
        np.testing.assert_array_equal(a.states, b.states)  # float64: replays exactly
        np.testing.assert_allclose(a.qpos, b.qpos, atol=1e-6)
        assert (a.target, a.duration_s, a.obj, a.source, a.success, a.seed, a.created_at, a.grasp) == (
            b.target, b.duration_s, b.obj, b.source, b.success, b.seed, b.created_at, b.grasp)
    with h5py.File(h5) as f:
        g = f["data/demo_1"]
        n = g.attrs["num_samples"]
        assert g["actions"].shape == (n, 2) and g["actions"].dtype == np.float32
        assert -1 <= g["actions"][()].min() and g["actions"][()].max() <= 1
        np.testing.assert_allclose(schema.from_actions(g["actions"][()], 15.0), g["action_dict/forces"][()], atol=1e-5)
        assert g["obs/target"].shape == (n, 2) and g["dones"][-1] == 1 and g["dones"][()].sum() == 1
        assert f["data"].attrs["total"] == sum(d.num_samples for d in demos)


def test_recorded_states_replay_the_demo(demos):
    from sim import Env
    from sim.model import PHYSICS_STATE

    d = demos[0]
    env = Env()
    env.reset(target=d.target)
    env.set_state(d.states[-1], PHYSICS_STATE)
    np.testing.assert_allclose(env.data.qpos[: env.n_units], d.qpos[-1], atol=1e-12)
    assert abs(env.data.time - d.t[-1]) < 1e-9


def _robomimic_info(path: Path, *args: str) -> subprocess.CompletedProcess:
    spec = importlib.util.find_spec("robomimic")
    assert spec is not None, "robomimic must be installed for this test (make test installs it with --no-deps)"
    script = Path(spec.submodule_search_locations[0]) / "scripts" / "get_dataset_info.py"
    return subprocess.run([sys.executable, str(script), "--dataset", str(path), *args],
                          capture_output=True, text=True, timeout=60, check=False)


def test_robomimic_get_dataset_info_reads_it(h5):
    r = _robomimic_info(h5, "--verbose")
    assert r.returncode == 0, r.stderr
    assert "total trajectories: 3" in r.stdout and "filter key valid with 1 demos" in r.stdout
    assert '"env_name": "SpiRobGrasp"' in r.stdout and "observation key target" in r.stdout
    r = _robomimic_info(h5, "--filter_key", "train")
    assert r.returncode == 0 and "total trajectories: 2" in r.stdout


def test_append_copies_old_demos_unchanged_and_numbers_new_ones(h5, demos):
    before = D.read(h5)
    names = D.append(h5, [demos[1]], mask="valid")
    after = D.read(h5)
    assert names == ["demo_3"] and len(after) == 4 and after.masks["valid"] == ("demo_2", "demo_3")
    for a, b in zip(before.demos, after.demos[:3], strict=True):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.forces, b.forces)


def test_append_creates_a_missing_file(tmp_path, demos):
    p = tmp_path / "new.h5"
    assert D.append(p, demos[:2]) == ["demo_0", "demo_1"]
    assert D.read(p).masks["train"] == ("demo_0", "demo_1")


def test_delete_writes_a_new_file_and_refuses_unknown_names(h5, tmp_path):
    out = tmp_path / "less.h5"
    digest = _digest(h5)
    assert D.delete(h5, ["demo_1"], out) == ["demo_0", "demo_2"]
    assert _digest(h5) == digest  # the source is untouched
    assert D.read(out).masks == {"train": ("demo_0",), "valid": ("demo_2",)}
    with pytest.raises(D.DatasetError, match="no such demo demo_7"):
        D.delete(h5, ["demo_7"])
    assert _digest(h5) == digest
    D.delete(h5, ["demo_0"])  # in place: a new file renamed over the old one
    assert D.read(h5).names == ["demo_1", "demo_2"]


def test_merge_renames_and_keeps_masks(h5, tmp_path):
    out = tmp_path / "merged.h5"
    names = D.merge([h5, h5], out)
    ds = D.read(out)
    assert names == [f"demo_{i}" for i in range(6)] and len(ds) == 6
    assert ds.masks["valid"] == ("demo_2", "demo_5")
    other = tmp_path / "other.h5"
    D.create(other, SimConfig(f_max_n=10.0))
    with pytest.raises(D.DatasetError, match="configuration differs"):
        D.merge([h5, other], tmp_path / "bad.h5")


def test_split_is_seeded_and_holds_out_at_least_one(h5):
    a = D.split(h5, 0.1, seed=1)
    b = D.split(h5, 0.1, seed=1)
    assert a == b and len(a["valid"]) == 1 and len(a["train"]) == 2
    assert D.split(h5, 0.67, seed=0)["valid"].__len__() == 2
    with pytest.raises(D.DatasetError, match="valid_ratio"):
        D.split(h5, 1.0)


def test_feature_stats_of_resampled_actions(demos):
    st = D.feature_stats(demos, 15.0)
    acts = np.concatenate([d.resampled(15.0) for d in demos])
    np.testing.assert_allclose(st["actions"]["mean"], acts.mean(axis=0))
    assert 0 <= min(st["actions"]["min"]) and max(st["actions"]["max"]) <= 15.0
    assert st["target"]["min"][0] == pytest.approx(-0.2) and st["duration_s"]["max"] == [pytest.approx(1.0)]
    with pytest.raises(D.DatasetError):
        D.feature_stats([], 15.0)


def test_export_csv(h5, tmp_path, demos):
    files = D.export_csv(h5, tmp_path / "csv")
    assert files[0].name == "index.csv" and len(files) == 4
    rows = files[1].read_text().strip().splitlines()
    assert rows[0] == "t_s,F_left_N,F_right_N" and len(rows) == 1 + demos[0].num_samples


# -- validation: every defect is named with its demo and field -----------------------------------
def _corrupt(src: Path, dst: Path, edit) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        edit(f)
    return dst


def _nan_forces(f):
    arr = f["data/demo_1/action_dict/forces"][()]
    arr[3, 0] = np.nan
    f["data/demo_1/action_dict/forces"][...] = arr


def _bad_shape(f):
    del f["data/demo_1/actions"]
    f["data/demo_1"].create_dataset("actions", data=np.zeros((5, 3), np.float32))


def _bad_mask(f):
    del f["mask/valid"]
    f["mask"].create_dataset("valid", data=np.array([b"demo_9"]))


def _env_name(f):
    f["data"].attrs["env_args"] = '{"env_name": "Lift", "type": 1, "env_kwargs": {}}'


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda f: f["data/demo_1"].__delitem__("obs/qpos"), "demo_1/obs/qpos: missing"),
        (_bad_shape, "demo_1/actions: expected shape"),
        (_nan_forces, "demo_1/action_dict/forces: contains NaN"),
        (lambda f: f["data/demo_1"].attrs.__setitem__("target", [0.5, 0.5]), "demo_1 attribute target: target (0.5000"),
        (lambda f: f["data/demo_2"].attrs.__setitem__("source", "robot"), "demo_2 attribute source"),
        (lambda f: f["data/demo_0"].attrs.__delitem__("duration_s"), "demo_0: missing attribute 'duration_s'"),
        (lambda f: f["data"].attrs.__setitem__("total", 7), "/data attribute total"),
        (_env_name, "not a spiroflow dataset (env_args.env_name is 'Lift'"),
        (lambda f: f["data"].move("demo_1", "episode_1"), "episode_1: demo groups must be named demo_<int>"),
        (_bad_mask, "/mask/valid: names demos that do not exist"),
    ],
)
def test_validation_names_demo_and_field(h5, tmp_path, edit, words):
    bad = _corrupt(h5, tmp_path / "bad.h5", edit)
    with pytest.raises(D.DatasetError) as e:
        D.validate(bad)
    assert words in str(e.value)


def test_not_hdf5_truncated_and_foreign_files(h5, tmp_path):
    txt = tmp_path / "notes.h5"
    txt.write_text("hello")
    with pytest.raises(D.DatasetError, match="not an HDF5 file"):
        D.read(txt)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(h5.read_bytes()[: h5.stat().st_size // 2])
    with pytest.raises(D.DatasetError):
        D.read(cut)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.create_dataset("x", data=[1, 2])
    with pytest.raises(D.DatasetError, match="no /data group"):
        D.read(foreign)
    with pytest.raises(D.DatasetError, match="no such dataset file"):
        D.read(tmp_path / "missing.h5")


def test_append_to_a_damaged_file_refuses_and_keeps_it(h5, tmp_path, demos):
    bad = _corrupt(h5, tmp_path / "bad.h5", _nan_forces)
    digest = _digest(bad)
    with pytest.raises(D.DatasetError, match="demo_1"):
        D.append(bad, [demos[0]])
    assert _digest(bad) == digest


def test_bad_new_demos_are_refused(tmp_path, demos):
    p = tmp_path / "d.h5"
    with pytest.raises(D.DatasetError, match="outside the workspace"):
        D.append(p, [replace(demos[0], target=(0.0, 0.5))])
    with pytest.raises(DemoError, match="forces: expected"):
        replace(demos[0], forces=np.zeros((3, 2)))
    assert not p.exists()


# -- crash safety ------------------------------------------------------------------------------
def _append_forever(src: Path, dst: Path, report: int) -> None:
    """A writer that appends back to back and writes each demo's name to the pipe ``report`` once its
    append is durable (renamed into place); it runs until it is killed."""
    demo = D.read(src).demos[0]
    while True:
        (name,) = D.append(dst, [demo])
        os.write(report, (name + "\n").encode())


def test_kill_during_saves_never_loses_earlier_demos(h5, tmp_path):
    """SIGKILL a process that appends back to back, 30 times at random moments while it saves; after
    every kill the dataset reads cleanly and holds every demo whose append the writer reported done."""
    dst = tmp_path / "crash.h5"
    rng = np.random.default_rng(0)
    reference = D.read(h5).demos[0]
    committed: set[str] = set()
    # A forked writer: a process of its own, killed as any would be, without a fresh interpreter's
    # imports (a second each) before its first save.
    fork = multiprocessing.get_context("fork")
    for _ in range(30):
        read_end, write_end = os.pipe()
        proc = fork.Process(target=_append_forever, args=(h5, dst, write_end), daemon=True)
        proc.start()
        os.close(write_end)
        with os.fdopen(read_end) as names:
            # Wait for one finished append, so the kill lands in a stream of saves, whatever the disk's speed.
            first = names.readline().strip()
            assert first, "the writer exited before its first append"
            time.sleep(rng.uniform(0.0, 0.4))
            os.kill(proc.pid, signal.SIGKILL)
            proc.join(timeout=30)
            assert proc.exitcode == -signal.SIGKILL
            committed |= {first, *names.read().split()}
        ds = D.read(dst)  # raises if the kill left a damaged file
        # Every append the writer reported survived; at most the one in flight at the kill also landed.
        assert committed <= set(ds.names) and len(ds) <= len(committed) + 1
        for d in ds.demos:
            np.testing.assert_array_equal(d.states, reference.states)
        committed = set(ds.names)


# -- a file carries nothing but its own data ---------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(HOSTILE))
def test_links_mapped_storage_and_filters_are_refused_naming_the_member(kind, tmp_path):
    member = craft(D.DEFAULT_DATASET, tmp_path / "hostile.h5", kind)
    with pytest.raises(D.DatasetError) as e:
        D.validate(tmp_path / "hostile.h5")
    assert str(e.value).startswith(member + ":")
    with pytest.raises(D.DatasetError, match=member):  # merge reads through the same check
        D.merge([D.DEFAULT_DATASET, tmp_path / "hostile.h5"], tmp_path / "merged.h5")
    assert not (tmp_path / "merged.h5").exists()


def test_a_soft_link_within_its_own_demo_is_data(tmp_path):
    dst = tmp_path / "linked.h5"
    shutil.copy(D.DEFAULT_DATASET, dst)
    with h5py.File(dst, "a") as f:
        f["data/demo_0/forces_again"] = h5py.SoftLink("action_dict/forces")  # relative, inside demo_0
    assert len(D.validate(dst)) == 30
