"""Batched open-loop rollouts through MuJoCo's multithreaded ``mujoco.rollout``.

Trials may differ in target, object, obstacles, force sequence and length. Trials with the same scene
share one compiled model (the target is a mocap position carried in the control array, so no
model is copied); within a group they are run in chunks of similar length, padded with their
hold value, and each trial's state is read at its own last step. The results are the same
GraspResults that :meth:`sim.env.Env.execute` returns for the same inputs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from sim.cage import STATE_SPEC, cage_inputs, cage_outcome, pull_steps
from sim.config import ObjectSpec, Obstacle, SimConfig
from sim.controls import ForceFn, force_controls
from sim.env import Env
from sim.metrics import PULL_DIRECTIONS, GraspResult, ModelIndex, object_contacts
from sim.model import build_model

CONTROL_SPEC = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_MOCAP_POS
"""Rollout controls carry the two tensions and the object's mocap position (the target)."""
MAX_SCENES = 128
"""Compiled scenes a runner keeps (the oldest is dropped first)."""
DEFAULT_CHUNK = 32
"""Trials per rollout call: keeps the returned trajectories to ~50 MB without costing speed."""


@dataclass(frozen=True)
class Trial:
    """One open-loop grasp attempt.

    Attributes:
        target: Object position (x, z) [m].
        controls: Per-step tensions including the hold, shape (n, 2) [N].
        obj: The object.
        seed: Reset seed (initial-noise draw).
        obstacles: Obstacles of this trial; ``None`` takes the runner's.
    """

    target: tuple[float, float]
    controls: np.ndarray = field(repr=False)
    obj: ObjectSpec = ObjectSpec()
    seed: int = 0
    obstacles: tuple[Obstacle, ...] | None = None


def make_trial(
    force_fn: ForceFn,
    duration: float,
    target: tuple[float, float],
    cfg: SimConfig,
    obj: ObjectSpec = ObjectSpec(),
    time_scale: float = 1.0,
    seed: int = 0,
    obstacles: tuple[Obstacle, ...] | None = None,
) -> Trial:
    """A Trial that runs ``force_fn`` over ``time_scale·duration`` and then holds (as Env.execute)."""
    target = cfg.workspace.validate(target)
    return Trial(target, force_controls(force_fn, duration, time_scale, cfg), obj, seed, obstacles)


Scene = tuple[ObjectSpec, tuple[Obstacle, ...]]
"""What one compiled model holds: the object and the obstacles."""


class BatchRunner:
    """Runs many Trials in parallel threads and judges each like ``Env.execute``.

    Args:
        cfg: Simulator configuration.
        obstacles: Fixed obstacles, shared by all trials.
        n_threads: Worker threads for ``mujoco.rollout``.
        chunk: Trials per rollout call.
    """

    def __init__(
        self,
        cfg: SimConfig | None = None,
        obstacles: tuple[Obstacle, ...] = (),
        n_threads: int = 2,
        chunk: int = DEFAULT_CHUNK,
    ) -> None:
        self.cfg = cfg or SimConfig()
        self.obstacles = tuple(obstacles)
        self.n_threads = max(1, int(n_threads))
        self.chunk = max(1, int(chunk))
        self._envs: dict[Scene, Env] = {}

    def _scene(self, tr: Trial) -> Scene:
        return tr.obj, self.obstacles if tr.obstacles is None else tuple(tr.obstacles)

    def _env(self, scene: Scene) -> Env:
        if scene not in self._envs:
            # Per-trial obstacles make a model per placement (~1 MB, ~6 ms to build): keep the newest.
            if len(self._envs) >= MAX_SCENES:
                del self._envs[next(iter(self._envs))]
            env = Env(self.cfg, scene[1])
            env.reset(obj=scene[0])
            self._envs[scene] = env
        return self._envs[scene]

    def _datas(self, model: mujoco.MjModel) -> list[mujoco.MjData]:
        return [mujoco.MjData(model) for _ in range(self.n_threads)]

    def final_states(self, trials: Sequence[Trial], progress: Callable[[int], None] | None = None) -> list[np.ndarray]:
        """Roll every trial out and return its state (FULLPHYSICS) after its last step."""
        out: list[np.ndarray | None] = [None] * len(trials)
        groups: dict[Scene, list[int]] = {}
        for i, tr in enumerate(trials):
            groups.setdefault(self._scene(tr), []).append(i)
        for scene, members in groups.items():
            env = self._env(scene)
            model = env.model
            datas = self._datas(model)
            members = sorted(members, key=lambda i: len(trials[i].controls))
            for c0 in range(0, len(members), self.chunk):
                ids = members[c0 : c0 + self.chunk]
                lengths = [len(trials[i].controls) for i in ids]
                nstep = max(lengths)
                init = np.empty((len(ids), mujoco.mj_stateSize(model, STATE_SPEC)))
                ctrl = np.empty((len(ids), nstep, 5))
                for r, i in enumerate(ids):
                    tr = trials[i]
                    env.reset(target=tr.target, seed=tr.seed)
                    mujoco.mj_getState(model, env.data, init[r], STATE_SPEC)
                    ctrl[r, : lengths[r], :2] = tr.controls
                    ctrl[r, lengths[r] :, :2] = tr.controls[-1]
                    ctrl[r, :, 2:] = (tr.target[0], 0.0, tr.target[1])
                states, _ = mj_rollout.rollout(
                    model, datas, init, ctrl, control_spec=CONTROL_SPEC, nstep=nstep
                )
                for r, i in enumerate(ids):
                    out[i] = states[r, lengths[r] - 1].copy()
                if progress is not None:
                    progress(len(ids))
        return out  # type: ignore[return-value]

    def run(
        self,
        trials: Sequence[Trial],
        check_cage: bool = True,
        progress: Callable[[int], None] | None = None,
    ) -> list[GraspResult]:
        """Execute all trials; returns one GraspResult per trial, in order."""
        finals = self.final_states(trials, progress)
        results: list[GraspResult] = []
        pending: list[tuple[int, int]] = []  # (trial index, reference link) awaiting the cage test
        for i, (tr, st) in enumerate(zip(trials, finals, strict=True)):
            env = self._env(self._scene(tr))
            env.target = tr.target
            mujoco.mj_setState(env.model, env.data, st, STATE_SPEC)
            env.data.ctrl[:2] = tr.controls[-1]
            res = env.judge(check_cage=False)
            results.append(res)
            if check_cage and res.enclosed:
                pending.append((i, self._ref_link(env)))
        if pending:
            self._cage_batch(trials, finals, results, pending)
        return results

    @staticmethod
    def _ref_link(env: Env) -> int:
        links, _ = object_contacts(env.model, env.data, env.index)
        return int(links.max())

    def _cage_batch(
        self,
        trials: Sequence[Trial],
        finals: list[np.ndarray],
        results: list[GraspResult],
        pending: list[tuple[int, int]],
    ) -> None:
        by_scene: dict[Scene, list[tuple[int, int]]] = {}
        for i, ref in pending:
            by_scene.setdefault(self._scene(trials[i]), []).append((i, ref))
        for scene, items in by_scene.items():
            env = self._env(scene)
            n = env.n_units
            rm = build_model(self.cfg, scene[0], scene[1], release=True)
            rd = mujoco.MjData(rm)
            ridx = ModelIndex.of(rm)
            datas = self._datas(rm)
            steps = pull_steps(rm)
            per_chunk = max(1, self.chunk // PULL_DIRECTIONS)  # each grasp makes PULL_DIRECTIONS rollouts
            for c0 in range(0, len(items), per_chunk):
                part = items[c0 : c0 + per_chunk]
                starts, ctrls = [], []
                for i, _ in part:
                    mujoco.mj_setState(env.model, env.data, finals[i], STATE_SPEC)
                    s, c = cage_inputs(
                        rm, rd, n, env.data.qpos[:n].copy(), env.data.qvel[:n].copy(),
                        trials[i].target, trials[i].controls[-1],
                    )
                    starts.append(s)
                    ctrls.append(c)
                init = np.concatenate(starts)
                ctrl = np.repeat(np.concatenate(ctrls)[:, None, :], steps, axis=1)
                states, _ = mj_rollout.rollout(
                    rm, datas, init, ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL, nstep=steps
                )
                for r, (i, ref) in enumerate(part):
                    sl = slice(r * PULL_DIRECTIONS, (r + 1) * PULL_DIRECTIONS)
                    caged, slip = cage_outcome(rm, rd, ridx, ref, init[sl], states[sl, -1])
                    results[i] = replace(results[i], caged=caged, max_slip_m=slip)
