"""The live simulation and the app state, in process: recording, replay, play, controls, validation."""

import time

import numpy as np
import pytest

from app.checks import Controls, RequestError, check_int
from app.live import LiveSim
from app.plots import SAMPLE_N, band_data
from app.scene import outline_segments, table_point
from app.state import AppState
from data import dataset
from data.dataset import DEFAULT_DATASET
from sim import Workspace, scripted_grasp
from sim.model import PHYSICS_STATE


def test_teleop_forces_move_the_arm_and_bad_forces_are_refused():
    sim = LiveSim()
    sim.advance(100)
    rest = sim.env.data.qpos.copy()
    sim.set_forces(np.array([6.0, 0.0]))
    sim.advance(400)
    assert np.abs(sim.env.data.qpos - rest).max() > 0.05
    assert sim.frame().forces.tolist() == [6.0, 0.0]
    with pytest.raises(ValueError, match="0..15"):
        sim.set_forces(np.array([16.0, 0.0]))
    with pytest.raises(ValueError, match="finite"):
        sim.set_forces(np.array([np.nan, 0.0]))
    assert sim.forces.tolist() == [6.0, 0.0]


def test_a_failing_frame_listener_does_not_stop_the_simulation_thread():
    """A listener that raises (as the UI library can when updated from two threads) costs its frame,
    not the physics: the thread keeps stepping and the other listeners keep receiving frames."""
    sim = LiveSim()
    seen = []
    calls = {"n": 0}

    def flaky(frame):
        calls["n"] += 1
        if calls["n"] <= 2:
            raise RuntimeError("deque mutated during iteration")

    sim.add_listener(flaky)
    sim.add_listener(seen.append)
    sim.start()
    try:
        deadline = time.monotonic() + 20
        while len(seen) < 10 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sim.stop()
    assert len(seen) >= 10 and calls["n"] >= 10
    assert sim.listener_errors == 2


def test_recording_samples_at_the_dataset_rate_from_rest_and_replays_exactly(tmp_path):
    sim = LiveSim()
    sim.reset(target=(-0.144, 0.317))
    sim.set_forces(np.array([2.0, 1.0]))
    sim.advance(300)  # the arm moves before Record: the recording must still start at rest
    sim.start_recording()
    assert np.allclose(sim.env.data.qpos, 0.0)
    sim.advance(250)  # at 0 N: Record starts from rest with the tendons slack
    sim.set_forces(np.array([2.0, 1.0]))
    sim.advance(250)
    sim.set_forces(np.array([5.0, 0.5]))
    sim.advance(250)
    demo, result = sim.stop_recording()
    assert not sim.recording
    assert demo.source == "teleop" and demo.target == (-0.144, 0.317)
    assert demo.duration_s == pytest.approx(1.5)
    assert np.allclose(np.diff(demo.t), 0.02)  # 50 Hz
    assert demo.forces[0].tolist() == [0.0, 0.0] and demo.forces[-1].tolist() == [5.0, 0.5]
    assert [2.0, 1.0] in demo.forces.tolist()
    assert demo.success == result.enclosed
    # Saved and read back, the demo is the same; replaying it shows its recorded states.
    path = tmp_path / "d.h5"
    dataset.append(path, [demo])
    back = dataset.read(path).demos[0]
    assert np.array_equal(back.states, demo.states)
    sim.replay(back)
    sim.advance(int(0.5 / sim.cfg.timestep_s))
    k = int(np.searchsorted(back.t, sim.env.data.time, side="right")) - 1
    assert np.allclose(sim.env.get_state(PHYSICS_STATE)[1:], back.states[k][1:])
    sim.advance(int(1.1 / sim.cfg.timestep_s))  # past the 1.5 s demo's end
    assert sim.mode == "teleop"


def test_play_runs_a_force_function_and_reports_the_grasp():
    sim = LiveSim()
    target = (-0.144, 0.317)
    sim.reset(target=target)
    sched = scripted_grasp(target)
    results = []
    sim.play(sched, sched.duration, on_done=results.append)
    assert sim.mode == "play"
    sim.advance(int((sched.duration + sim.cfg.hold_s) / sim.cfg.timestep_s) + 5)
    assert sim.mode == "teleop" and results == []  # the verdict waits for the UI thread, never runs on the physics'
    assert sim.events.drain() >= 1 and len(results) == 1
    # The same schedule through Env.execute gives the same verdict.
    assert results[0].enclosed == sim.env.execute(sched, sched.duration).enclosed


def test_stop_without_recording_and_too_short_recordings():
    sim = LiveSim()
    assert sim.stop_recording() is None
    sim.start_recording()
    assert sim.stop_recording() is None  # no time has passed: nothing to save


def test_table_point_and_outlines():
    # A ray from above, straight down at (0.1, 0.2).
    assert table_point(np.array([0.1, 1.0, 0.2]), np.array([0.0, -1.0, 0.0])) == pytest.approx((0.1, 0.2))
    o = np.array([0.0, 0.84, 0.30])
    d = np.array([0.2, 0.0, 0.25]) - o
    assert table_point(o, d / np.linalg.norm(d)) == pytest.approx((0.2, 0.25))
    assert table_point(o, np.array([0.0, 1.0, 0.0])) is None  # pointing up, away from the table
    ws = Workspace()
    segs = outline_segments(ws.contains, (-0.3, 0.3), (-0.15, 0.4))
    assert segs.shape[1:] == (2, 3) and len(segs) > 100
    r = np.hypot(segs[:, :, 0], segs[:, :, 2])
    assert r.max() == pytest.approx(ws.r_out, abs=0.005)


def test_band_data_columns():
    f = np.random.default_rng(0).uniform(0, 15, (SAMPLE_N, 80, 2))
    cols = band_data(f)
    assert len(cols) == 1 + 2 * SAMPLE_N + 6
    assert all(c.shape == (80,) for c in cols)
    assert np.allclose(cols[1], f[0, :, 0]) and np.allclose(cols[2], f[0, :, 1])
    assert np.allclose(cols[1 + 2 * SAMPLE_N], f[:, :, 0].mean(0))


def test_controls_one_holder():
    c = Controls()
    assert c.claim(1) and c.claim(1)
    assert not c.claim(2)
    c.release(2)
    assert c.holder == 1
    c.release(1)
    assert c.claim(2) and c.holder == 2


def test_app_state_works_on_a_copy_and_validates(tmp_path):
    st = AppState(None, tmp_path)
    assert st.dataset_path == tmp_path / "demos.h5"
    assert st.dataset_path.read_bytes() == DEFAULT_DATASET.read_bytes()
    assert st.data.num_demos() == 30
    with pytest.raises(RequestError, match="outside the workspace"):
        st.target([0.0, 0.2])
    with pytest.raises(RequestError, match="two numbers"):
        st.target("left")
    with pytest.raises(RequestError, match="no policy in use"):
        st.policies.sample([0.1, 0.3])
    with pytest.raises(RequestError, match="n must be"):
        st.policies.sample([0.1, 0.3], n=0)
    with pytest.raises(RequestError, match="nothing to save"):
        st.data.save_pending()
    with pytest.raises(RequestError, match="no demo"):
        st.data.delete_demo("demo_99")
    before = st.dataset_path.read_bytes()
    with pytest.raises(RequestError, match="not a valid spiroflow dataset"):
        st.data.upload(b"not an hdf5 file", "../../etc/passwd")
    assert st.dataset_path.read_bytes() == before
    assert not list((tmp_path / "uploads").glob("*.partial"))
    for bad in (1.5, True, "3", float("nan")):
        with pytest.raises(RequestError):
            check_int(bad, "n", 1, 10)


def test_sequence_ends_and_frames_reach_the_ui_thread_and_a_raising_callback_never_stops_the_physics():
    """The physics thread calls no UI code: a grasp's verdict and every frame run on the UI thread.
    A verdict callback that raises there is logged and counted; the physics keeps real time and the
    next grasp's verdict still arrives."""
    import threading

    sim = LiveSim()
    target = (-0.144, 0.317)
    sim.reset(target=target)
    sched = scripted_grasp(target)
    threads: set[str] = set()
    verdicts = []
    sim.add_listener(lambda _f: threads.add(threading.current_thread().name))

    def raising(res):
        threads.add(threading.current_thread().name)
        raise RuntimeError("deque mutated during iteration")

    def kept(res):
        threads.add(threading.current_thread().name)
        verdicts.append(res.enclosed)

    sim.speed = 4.0  # sim seconds per wall second, to keep the test short
    sim.start()
    try:
        for on_done in (raising, kept):
            sim.play(sched, sched.duration, on_done=on_done)
            deadline = time.monotonic() + 60
            while sim.mode == "play" and time.monotonic() < deadline:
                time.sleep(0.05)
            assert sim.mode == "teleop"
        deadline = time.monotonic() + 10
        while not verdicts and time.monotonic() < deadline:
            time.sleep(0.05)
        t0 = sim.frame().time_s
        time.sleep(0.5)
        assert sim.frame().time_s > t0  # the physics thread is alive and stepping
    finally:
        sim.stop()
    assert verdicts == [True]
    assert sim.listener_errors == 1
    assert threads == {"spiroflow-ui"}


def test_play_and_replay_are_refused_while_recording_and_the_recording_stays():
    sim = LiveSim()
    sim.set_forces(np.array([6.0, 0.0]))
    sim.advance(100)
    sim.start_recording()
    assert sim.forces.tolist() == [0.0, 0.0]  # Record starts from rest at 0 N
    sim.advance(50)
    sched = scripted_grasp()
    with pytest.raises(RequestError, match="a grasp would end it") as e:
        sim.play(sched, sched.duration)
    assert e.value.status == 409
    sim.advance(50)
    demo, _ = sim.stop_recording()
    with pytest.raises(RequestError, match="a replay would end it"):
        sim.start_recording()
        sim.replay(demo)
    assert sim.recording and sim.mode == "teleop"
    assert demo.duration_s == pytest.approx(0.2, abs=0.03)
