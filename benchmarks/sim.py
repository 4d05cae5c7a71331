"""Simulator speed: single-thread steps/s (arm free, wrapped), real-time factor, batched trials/s.

Prints a Markdown table. Every ratio is against a baseline measured in the same process.

    .venv/bin/python -m benchmarks.sim [--n 1000] [--seconds 3.0] [--tendon-friction 0.4 [--stick-slip]]

With ``--tendon-friction`` the physics has cable friction: every path steps it in Python
(``sim.capstan``), the loop one trial after another on one thread, the runner on its threads
(MuJoCo releases the GIL inside each step). Goal there: ≥ 1.5× the loop on 2 threads. ``--stick-slip``
gives the cables memory (``SimConfig.tendon_stick_slip``), on the same paths.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from tqdm import tqdm

from sim import DEFAULT_TARGET, BatchRunner, Env, RampSchedule, SimConfig, make_trial, scripted_grasp


def steps_per_s(env: Env, forces: np.ndarray, nstep: int, repeats: int) -> tuple[float, int]:
    """Median steps/s of nstep physics steps from the env's current state, and the contact count there."""
    start = env.get_state()
    rates = []
    for _ in range(repeats):
        env.set_state(start)
        env.data.ctrl[:2] = forces
        t0 = time.perf_counter()
        env.advance(nstep)  # mj_step(nstep), or capstan steps with cable friction
        rates.append(nstep / (time.perf_counter() - t0))
    return statistics.median(rates), int(env.data.ncon)


def random_trials(cfg: SimConfig, n: int, seconds: float, seed: int) -> list:
    """n open-loop trials of ``seconds`` sim time each: random 3-phase schedules at uniform targets."""
    rng = np.random.default_rng(seed)
    targets = cfg.workspace.sample_uniform(n, rng)
    run = seconds - cfg.hold_s
    trials = []
    for tgt in targets:
        d = rng.dirichlet([2, 2, 2]) * run
        f = rng.uniform(0, 1, (3, 2)) ** 2 * cfg.f_max_n
        sched = RampSchedule.of(np.column_stack([d, f]))
        trials.append(make_trial(sched, run, tuple(tgt), cfg))
    return trials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="number of open-loop trials (default 1000)")
    ap.add_argument("--seconds", type=float, default=3.0, help="sim seconds per trial, hold included (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tendon-friction", type=float, default=0.0, metavar="MU", help="cable friction μ [1/rad] (default 0)")
    ap.add_argument("--stick-slip", action="store_true", help="stick-slip cables with memory (needs --tendon-friction)")
    a = ap.parse_args()
    cfg = SimConfig(tendon_friction=a.tendon_friction, tendon_stick_slip=a.stick_slip)
    kind = "stick-slip " if cfg.tendon_stick_slip else ""
    path = "mujoco.rollout" if cfg.tendon_friction == 0 else f"{kind}capstan steps (μ = {cfg.tendon_friction:g})"
    loop = "mj_step" if cfg.tendon_friction == 0 else "capstan steps"

    env = Env(cfg)
    env.reset(target=DEFAULT_TARGET)
    free_rate, free_con = steps_per_s(env, np.array([0.0, 0.0]), 2000, 7)
    sched = scripted_grasp()
    env.execute(sched, sched.duration, check_cage=False)
    wrap_rate, wrap_con = steps_per_s(env, sched(np.array([sched.duration]))[0], 2000, 7)

    trials = random_trials(cfg, a.n, a.seconds, a.seed)
    nsteps = sum(len(t.controls) for t in trials)

    t0 = time.perf_counter()
    for tr in tqdm(trials, desc=f"python {loop} loop", leave=False):
        env.reset(target=tr.target, obj=tr.obj, seed=tr.seed)
        env.run_controls(tr.controls)
    t_loop = time.perf_counter() - t0

    timings = {}
    for threads in (1, 2):
        runner = BatchRunner(cfg, n_threads=threads)
        bar = tqdm(total=len(trials), desc=f"{path}, {threads} thread(s)", leave=False)
        t0 = time.perf_counter()
        runner.run(trials, check_cage=False, progress=bar.update)
        timings[threads] = time.perf_counter() - t0
        bar.close()

    dt = cfg.timestep_s
    print(f"\n## Simulator speed (dt = {dt * 1000:.0f} ms, {cfg.spiral.n_units} hinges, implicitfast)\n")
    print("| measurement | contacts | steps/s | real-time factor |")
    print("| --- | --- | --- | --- |")
    print(f"| single thread, arm free (rest, zero force) | {free_con} | {free_rate:,.0f} | {free_rate * dt:.1f}× |")
    print(f"| single thread, wrapped (scripted grasp, held) | {wrap_con} | {wrap_rate:,.0f} | {wrap_rate * dt:.1f}× |")
    print(f"\n## {a.n} open-loop trials, {a.seconds:g} s of sim each ({nsteps:,} steps)\n")
    print("| path | wall [s] | trials/s | steps/s | vs Python loop |")
    print("| --- | --- | --- | --- | --- |")
    print(f"| plain Python loop over {loop}, 1 thread | {t_loop:.1f} | {a.n / t_loop:.2f} | {nsteps / t_loop:,.0f} | 1.00× |")
    for threads, t in timings.items():
        print(f"| BatchRunner: {path}, {threads} thread(s) | {t:.1f} | {a.n / t:.2f} | {nsteps / t:,.0f} | {t_loop / t:.2f}× |")
    goal = "1.8" if cfg.tendon_friction == 0 else "1.5"
    print(f"\nGoals: batched with 2 threads ≥ {goal}× the Python loop; ≥ 10× real time wrapped on one core.")


if __name__ == "__main__":
    from benchmarks import record

    record.run(main, "bench_sim", 'Simulator speed: steps/s, real-time factor, batched trials/s against a Python loop')
