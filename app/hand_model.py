"""Can a person record a grasp? A hand model teleoperates the live app through ``/api/forces``.

    spiroflow hand-model [--data FILE.h5] [--n 50] [--speed 0.25] [--noise 0.5] [--lag 0.2] \\
        [--seed 0] [--target-seed 1] -o runs/hand_model

The model of a person at the sliders: at each of 50 band targets (scrambled Halton, seeded) the app
shows the ghost of the nearest enclosing demo (or its mirror image) and the hand follows it. Its
command, sent 30 times a wall second as ``POST /api/forces``, is the ghost's forces at the sim time
it saw ``--lag`` wall seconds ago, plus smooth hand noise of sd ``--noise`` N per tendon (a per-tendon
offset plus a slow wobble in wall time, ``sim.controls.hand_noise``). The live arm runs at
``--speed`` × real time (``POST /api/speed``), so the lag and the wobble are that much shorter in
simulated time: what slow motion buys a person. When the ghost ends, the hand holds its last
forces (noise included) for the simulator's hold time, then stops the recording; the app's verdict
(``GraspResult.enclosed``) is the result.

Each miss is then given to *Refine* (:mod:`data.refine`, as ``spiroflow demos refine``), and the share
it rescues is reported. Targets are done one by one into ``DIR/trials.jsonl``, so an interrupted
run resumes where it stopped. The physics is the dataset's (``--data``; default the shipped
30-demo dataset, the block mount). The result is the record ``DIR/hand_model.json``; the README's
rows come from its copies in results/.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import requests

from app.guide import ghost_of, nearest
from app.server import start
from data import dataset
from data.refine import Refiner
from data.region import TRAINING_BAND
from data.stats import wilson_interval
from sim.controls import hand_noise
from sim.errors import SpiroflowError

HAND_HZ = 30.0

def _follow(running: Any, target: tuple[float, float], a: argparse.Namespace, rng: np.random.Generator) -> dict[str, Any]:
    """One teleoperated recording at ``target``: the hand model through the HTTP API; returns its row."""
    state, sim, url = running.state, running.state.sim, running.url.rstrip("/")
    sim.reset(target=target)
    found = nearest(state.data.demo_summaries(), sim.target, sim.obj.to_dict())
    if found is None:
        raise SystemExit("the dataset has no enclosing demo to follow")
    ghost = ghost_of(state.data.demo(found[0]), found[1], found[2])
    requests.post(f"{url}/api/speed", json={"speed": a.speed}, timeout=10).raise_for_status()
    run_sim_s = float(ghost.t[-1]) + sim.cfg.hold_s
    wall_s = run_sim_s / a.speed + a.lag + 1.0
    noise = hand_noise(int(wall_s * HAND_HZ) + 2, 1.0 / HAND_HZ, a.noise, rng)  # (n, 2) [N] in wall time
    sim.start_recording()
    walls: list[float] = []
    sims: list[float] = []
    w0, k, sent = time.perf_counter(), 0, 0
    while True:
        w = time.perf_counter() - w0
        t_sim = sim.frame().time_s
        walls.append(w)
        sims.append(t_sim)
        if t_sim >= run_sim_s:
            break
        # What the hand saw `lag` wall seconds ago: the sim time then, and the ghost's forces at it.
        i = bisect.bisect_right(walls, w - a.lag) - 1
        seen = sims[i] if i >= 0 else 0.0
        g = np.array([np.interp(min(seen, ghost.t[-1]), ghost.t, ghost.forces[:, j]) for j in (0, 1)]) if i >= 0 else np.zeros(2)
        f = np.clip(g + noise[min(k, len(noise) - 1)], 0.0, sim.cfg.f_max_n)
        requests.post(f"{url}/api/forces", json={"forces": [round(float(v), 4) for v in f]}, timeout=10).raise_for_status()
        sent += 1
        k += 1
        time.sleep(max(0.0, w0 + k / HAND_HZ - time.perf_counter()))
    out = sim.stop_recording()
    assert out is not None
    demo, res = out
    return {"target": list(sim.target), "ghost": found[0], "mirrored": found[1], "ghost_distance_m": found[2],
            "enclosed": res.enclosed, "caged": res.caged, "links": res.links_in_contact,
            "min_distance_m": res.min_distance_m, "sent": sent, "wall_s": time.perf_counter() - w0,
            "sent_hz": sent / max(1e-9, time.perf_counter() - w0), "_demo": demo}


def _rate(k: int, n: int) -> dict[str, Any]:
    lo, hi = wilson_interval(k, n)
    return {"successes": k, "n": n, "success_rate": k / n if n else math.nan, "ci95": [lo, hi]}


def run(a: argparse.Namespace) -> None:
    """The benchmark: follow at every target not done yet, Refine the misses, write the result."""
    a.workdir = Path(a.output)
    a.data = Path(a.data)
    if not a.data.is_file():
        raise SpiroflowError(f"--data {a.data}: no such file")
    a.workdir.mkdir(parents=True, exist_ok=True)
    log_path, miss_path = a.workdir / "trials.jsonl", a.workdir / "misses.h5"
    rows = [json.loads(line) for line in log_path.read_text().splitlines()][: a.n] if log_path.exists() else []
    src = a.data
    cfg = dataset.read(src).cfg
    targets = TRAINING_BAND.sample(a.n, seed=a.target_seed)
    t0 = time.perf_counter()
    if len(rows) < a.n:
        app_dir = Path(tempfile.mkdtemp(prefix="hand_app_"))
        served = None
        if a.data.resolve() != Path(dataset.DEFAULT_DATASET).resolve():  # the app writes to its dataset: a copy
            served = app_dir / "ghosts.h5"
            shutil.copyfile(a.data, served)
        running = start(port=0, dataset=served, workdir=app_dir)
        try:
            for i in range(len(rows), a.n):
                row = _follow(running, (float(targets[i][0]), float(targets[i][1])), a, np.random.default_rng([a.seed, i]))
                demo = row.pop("_demo")
                if not row["enclosed"]:
                    row["miss_demo"] = dataset.append(miss_path, [demo], cfg)[-1]
                rows.append(row)
                with log_path.open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                print(f"[{i + 1}/{a.n}] {row['target']} enclosed={row['enclosed']} links={row['links']} "
                      f"ghost {row['ghost']}{' mirrored' if row['mirrored'] else ''} at {1000 * row['ghost_distance_m']:.0f} mm, "
                      f"{row['sent_hz']:.1f} Hz", flush=True)
        finally:
            running.stop()
    refined = _refine(rows, miss_path, cfg, a) if not a.no_refine else []
    _report(rows, refined, a, time.perf_counter() - t0)


def _refine(rows: list[dict[str, Any]], miss_path: Path, cfg: Any, a: argparse.Namespace) -> list[dict[str, Any]]:
    """Refine each miss (resumable: WORKDIR/refine.jsonl)."""
    path = a.workdir / "refine.jsonl"
    done = {r["miss_demo"]: r for r in map(json.loads, path.read_text().splitlines())} if path.exists() else {}
    misses = [r for r in rows if "miss_demo" in r]
    if not misses:
        return []
    demos = {d.name: d for d in dataset.read(miss_path).demos}
    refiner = Refiner(cfg)
    for r in misses:
        if r["miss_demo"] in done:
            continue
        out = refiner.refine(demos[r["miss_demo"]])
        rec = {"miss_demo": r["miss_demo"], "rescued": out.rescued, "caged": out.result.caged if out.rescued else False,
               "rollouts": out.rollouts, "time_scale": out.time_scale, "rms_change_n": out.rms_change_n,
               "open_loop_replay_enclosed": out.original.enclosed}
        done[r["miss_demo"]] = rec
        with path.open("a") as fh:
            fh.write(json.dumps(rec) + "\n")
        print(f"refine {r['miss_demo']}: rescued={out.rescued} ({out.rms_change_n:.2f} N RMS, ×{out.time_scale:.2f})", flush=True)
    return [done[r["miss_demo"]] for r in misses]


def _report(rows: list[dict[str, Any]], refined: list[dict[str, Any]], a: argparse.Namespace, wall_s: float) -> None:
    n, k = len(rows), sum(r["enclosed"] for r in rows)
    rescued = sum(r["rescued"] for r in refined)
    rec = {
        "settings": {"n": a.n, "speed": a.speed, "noise_sd_n": a.noise, "lag_wall_s": a.lag, "hand_hz": HAND_HZ, "seed": a.seed,
                     "target_seed": a.target_seed},
        "enclosed": _rate(k, n), "caged": _rate(sum(r["caged"] for r in rows), n),
        "refine": {"misses": len(refined), "rescued": _rate(rescued, len(refined)) if refined else None,
                   "enclosed_after_refine": _rate(k + rescued, n)},
        "sent_hz_median": float(np.median([r["sent_hz"] for r in rows])),
        "open_loop_replay_of_misses_enclosed": sum(r["open_loop_replay_enclosed"] for r in refined),
        "hand_wall_s": round(sum(r["wall_s"] for r in rows), 1),
        "this_run_wall_s": round(wall_s, 1), "trials": rows, "refined": refined,
    }
    print(f"\nhand model at {a.speed:g}× (noise {a.noise:g} N, lag {a.lag:g} s), {n} band targets: "
          f"{k} enclosed ({100 * k / n:.0f} %); Refine rescued {rescued} of {len(refined)} misses "
          f"-> {100 * (k + rescued) / n:.0f} % in all")
    (a.workdir / "hand_model.json").write_text(json.dumps(rec, indent=1) + "\n")  # the CLI stamps it a record
    print(f"wrote {a.workdir / 'hand_model.json'}")


