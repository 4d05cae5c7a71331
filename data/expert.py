"""The expert demonstrator: a per-target CEM optimiser over the two-tendon schedule family of
:mod:`data.schedule_family`.

The paper's demonstrations came from a person teleoperating the tendons. Here an optimiser plays
that person: for one target and object it searches an 8-parameter family of smooth ramp schedules
(pack, sweep, wrap, settle) with the cross-entropy method over batched MuJoCo rollouts, and returns
a deterministic continuous U*(t) on [0, T] that grasps. The family and the search come from
the project's prototype coverage study, summarised in docs/data.md (successful wraps at F_max = 15 N
are mostly "hook" wraps: the near tendon swings the distal spiral past the object, then the far
tendon curls it back around).

"Near" is the tendon on the target's side (left for x < 0), so one parameter vector means the
mirror-image motion for a mirrored target.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from data.curves import ForceCurve
from data.schedule_family import (
    FAMILIES,
    N_PARAMS,
    TIGHTEN_PARAMS,
    hand_seeds,
    plan_curve,
    with_tightening,
)
from sim.config import ObjectSpec, SimConfig
from sim.metrics import GraspResult
from sim.rollout import BatchRunner, Trial, make_trial

UNSTABLE_SCORE = -10.0


def score(r: GraspResult) -> float:
    """Smooth CEM objective: links + 3·coverage/360° + 0.5·min(|winding|, 540°)/360° − 20·d_min [m]."""
    if not r.stable:
        return UNSTABLE_SCORE
    d = r.min_distance_m if math.isfinite(r.min_distance_m) else 1.0
    return r.links_in_contact + 3.0 * r.coverage_deg / 360.0 + 0.5 * min(abs(r.winding_deg), 540.0) / 360.0 - 20.0 * d


@dataclass(frozen=True)
class ExpertConfig:
    """CEM settings (4 × 32 rollouts per target: between the prototype study's screening and final budgets; docs/data.md).

    Attributes:
        iterations: CEM iterations per target.
        population: Rollouts per iteration (the first also holds the seeds).
        elites: Best samples that update the search distribution.
        init_std: Initial standard deviation in u-space.
        min_std: Floor on the standard deviation, keeps exploring.
        keep: Weight of the old mean/std in the update (0.2 → mostly the elites).
        verify_top: Enclosing candidates re-checked per iteration with the caging test.
        restarts: Fresh CEM runs (new seed, no starting vectors) when a run found no enclosing grasp.
        anchor_std: Search std around a neighbour's solution (``solve(anchor=...)``).
        anchor_weight: Score penalty per unit of u-space distance from that solution (a link of
            contact is worth 1, so staying within ~0.2 of the neighbour costs < half a link).
        stop_when_caged: Stop at the first iteration that yields a caged grasp (coverage runs);
            otherwise spend the whole budget and keep the best-scoring caged one (demos).
        robust_m: Score each candidate as the mean over the target and four targets this far
            away [m] (±radial, ±tangential; those inside R_val), so the schedule still grasps
            when the object is a little off: a learned policy's output for a new target is
            close to, not equal to, a demo's. 0 scores the target alone.
        seed: Seeds the sampling; the search is deterministic given it.
        tighten: Search the 10-parameter family, whose last phase tightens the wrap
            (:func:`data.schedule_family.decode`); warm starts and neighbours' solutions of 8
            parameters get the default tightening. On by default: it widens each plan's basin
            and raises R_val coverage (docs/adapt.md); False is the 8-parameter family that made
            the golden tests' reference results.
        family: The schedule family's tempo, a key of :data:`data.schedule_family.FAMILIES`:
            ``fast`` (default) or ``slow`` (stretched phases, tendon rates a hand can follow).
    """

    iterations: int = 4
    population: int = 32
    elites: int = 8
    init_std: float = 0.3
    min_std: float = 0.04
    keep: float = 0.2
    verify_top: int = 3
    restarts: int = 1
    anchor_std: float = 0.08
    anchor_weight: float = 2.0
    stop_when_caged: bool = True
    robust_m: float = 0.0
    seed: int = 0
    tighten: bool = True
    family: str = "fast"

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"unknown schedule family {self.family!r}; choose one of {', '.join(FAMILIES)}")
        if self.iterations < 1 or self.population < 2 or not (1 <= self.elites <= self.population):
            raise ValueError("ExpertConfig needs iterations >= 1, population >= 2 and 1 <= elites <= population")
        if not (0 < self.init_std and 0 < self.min_std and 0 <= self.keep < 1 and self.verify_top >= 1 and self.restarts >= 0):
            raise ValueError("ExpertConfig needs positive stds, 0 <= keep < 1, verify_top >= 1 and restarts >= 0")


@dataclass(frozen=True)
class ExpertResult:
    """What the expert found for one target.

    Attributes:
        target: (x, z) [m].
        obj: The object.
        params: Best parameter vector u (8,), or (10,) with tightening.
        curve: U*(t), the continuous force function; ``curve.duration_s`` is T [s].
        result: GraspResult of executing U*(t), with the caging test.
        rollouts: Rollouts spent.
        best_scores: Best score after each iteration.
    """

    target: tuple[float, float]
    obj: ObjectSpec
    params: np.ndarray = field(repr=False)
    curve: ForceCurve = field(repr=False)
    result: GraspResult
    rollouts: int
    best_scores: tuple[float, ...]

    @property
    def success(self) -> bool:
        """U* encloses the object."""
        return self.result.enclosed

    @property
    def duration_s(self) -> float:
        return self.curve.duration_s


class Expert:
    """Finds a grasping schedule per target with CEM over batched rollouts.

    Args:
        cfg: Simulator configuration.
        expert_cfg: CEM settings.
        runner: Batched rollout runner (2 threads by default).
    """

    def __init__(
        self, cfg: SimConfig | None = None, expert_cfg: ExpertConfig | None = None, runner: BatchRunner | None = None
    ) -> None:
        self.cfg = cfg or SimConfig()
        self.ecfg = expert_cfg or ExpertConfig()
        self.runner = runner or BatchRunner(self.cfg)
        self.n_params = N_PARAMS + (TIGHTEN_PARAMS if self.ecfg.tighten else 0)

    def curve(self, u: np.ndarray, target: tuple[float, float]) -> ForceCurve:
        """U*(t) for parameters u at ``target``: the ramp schedule, sampled by I^-1 and fitted by I."""
        return plan_curve(u, target, self.cfg.f_max_n, self.ecfg.family)

    def _trials(self, us: np.ndarray, target: tuple[float, float], obj: ObjectSpec) -> list[Trial]:
        out = []
        for u in us:
            c = self.curve(u, target)
            out.append(make_trial(c, c.duration_s, target, self.cfg, obj))
        return out

    def _neighbours(self, target: tuple[float, float]) -> list[tuple[float, float]]:
        """Targets ``robust_m`` away radially and tangentially that lie in R_val (none when off)."""
        d = self.ecfg.robust_m
        if d <= 0:
            return []
        x, z = target
        r = math.hypot(x, z)
        radial, tangent = np.array([x, z]) / r, np.array([-z, x]) / r
        pts = [np.array(target) + s * d * v for v in (radial, tangent) for s in (1.0, -1.0)]
        ws = self.cfg.workspace
        return [(float(p[0]), float(p[1])) for p in pts if bool(ws.contains(p[0], p[1]))]

    def _verify(
        self, us: np.ndarray, scores: np.ndarray, rolled: dict[bytes, tuple[Trial, np.ndarray]]
    ) -> list[tuple[int, float, np.ndarray, GraspResult]]:
        """Candidates with the caging test → (rank, score, u, result) each.

        ``rolled`` maps a parameter vector (its bytes) to its trial at the target and the final state
        that trial reached: the caging test starts from there, the rollout is not repeated.
        Rank 2: caged; 1: enclosed; 0: otherwise.
        """
        trials, finals = zip(*(rolled[u.tobytes()] for u in us), strict=True)
        checked = self.runner.cage(trials, finals)
        return [(2 if r.caged else 1 if r.enclosed else 0, float(s), u.copy(), r)
                for u, s, r in zip(us, scores, checked, strict=True)]

    def solve(
        self,
        target: tuple[float, float],
        obj: ObjectSpec = ObjectSpec(),
        warm: np.ndarray | None = None,
        seed: int | None = None,
        progress: Callable[[int], None] | None = None,
        anchor: np.ndarray | None = None,
    ) -> ExpertResult:
        """Search a grasping schedule for ``target``.

        Args:
            target: (x, z) [m] inside R_val.
            obj: The object to grasp.
            warm: Extra starting vectors (k, 8 or 10), e.g. solutions of nearby targets; tried first.
            anchor: A neighbour's solution (8 or 10,) to stay close to: the search first runs locally
                around it (std ``anchor_std``, score − ``anchor_weight``·|u − anchor|), so
                neighbouring demos use the same strategy and the target → schedule map stays
                smooth enough to learn; it falls back to the global search if that finds nothing.
            seed: Overrides ``ExpertConfig.seed``.
            progress: Called with the number of rollouts just finished.

        Returns:
            The best verified schedule (caged preferred, then enclosed, then the best score).
        """
        ec = self.ecfg
        target = self.cfg.workspace.validate(target)
        base_seed = ec.seed if seed is None else seed
        n = self.n_params
        seeds = hand_seeds(self.cfg.f_max_n, n)
        if warm is not None and len(warm):
            seeds = np.vstack([with_tightening(warm, n), seeds])
        res = None
        if anchor is not None:
            a = np.clip(with_tightening(anchor, n)[0], 0.0, 1.0)
            res = self._search(target, obj, a[None], np.random.default_rng([base_seed, 0]), progress, anchor=a)
        if res is None or not res.success:
            glob = self._search(target, obj, seeds[: ec.population], np.random.default_rng(base_seed), progress)
            res = glob if res is None else replace(glob, rollouts=glob.rollouts + res.rollouts)
        for r in range(1, ec.restarts + 1):
            if res.success:
                break
            # A fresh search from a new seed: successes are often needles that one population misses.
            alt = self._search(target, obj, np.empty((0, n)), np.random.default_rng([base_seed, r]), progress)
            better = (alt.result.caged, alt.result.enclosed, alt.best_scores[-1]) > (
                res.result.caged, res.result.enclosed, res.best_scores[-1])
            keep = alt if better else res
            res = replace(keep, rollouts=res.rollouts + alt.rollouts, best_scores=res.best_scores + alt.best_scores)
        return res

    def _scores(self, results: list[GraspResult], us: np.ndarray, places: int, anchor: np.ndarray | None) -> np.ndarray:
        """Each candidate's score (len(us),): the mean over the target and its neighbours (results are
        grouped by place), less the proximity penalty to ``anchor`` when there is one."""
        per_place = np.array([score(r) for r in results]).reshape(places, len(us))
        scores = per_place[0]
        for more in per_place[1:]:  # summed in this order, as the scores always were
            scores = scores + more
        scores = scores / places
        if anchor is not None:
            scores = scores - self.ecfg.anchor_weight * np.linalg.norm(us - anchor, axis=1)
        return scores

    def _search(
        self,
        target: tuple[float, float],
        obj: ObjectSpec,
        seeds: np.ndarray,
        rng: np.random.Generator,
        progress: Callable[[int], None] | None,
        anchor: np.ndarray | None = None,
    ) -> ExpertResult:
        """One CEM run (ExpertConfig.iterations), starting with ``seeds`` in its first population
        (around ``anchor`` with a proximity penalty when one is given)."""
        ec, n = self.ecfg, self.n_params
        mean, std = np.full(n, 0.5), np.full(n, ec.init_std)
        if anchor is not None:
            mean, std = anchor.copy(), np.full(n, ec.anchor_std)
        elite_u, elite_s = np.empty((0, n)), np.empty(0)
        best: tuple[int, float, np.ndarray, GraspResult] | None = None  # (rank, score, u, result)
        best_scores: list[float] = []
        verified: set[bytes] = set()
        rolled: dict[bytes, tuple[Trial, np.ndarray]] = {}  # u → (its trial at the target, final state)
        neighbours, rollouts = self._neighbours(target), 0
        for it in range(ec.iterations):
            n_rand = ec.population - (len(seeds) if it == 0 else 0)
            us = np.clip(rng.normal(mean, std, (n_rand, n)), 0.0, 1.0)
            if it == 0:
                us = np.vstack([seeds, us])
            # The target and its neighbours (robust score, ExpertConfig.robust_m) in one batch.
            trials = [tr for where in (target, *neighbours) for tr in self._trials(us, where, obj)]
            results, finals = self.runner.run_with_states(trials, check_cage=False, progress=progress)
            rollouts += len(trials)
            rolled.update((u.tobytes(), (tr, f)) for u, tr, f in zip(us, trials, finals, strict=False))
            scores = self._scores(results, us, 1 + len(neighbours), anchor)
            results = results[: len(us)]
            # Elitist memory: elites come from this population and the previous elites.
            pool_u, pool_s = np.vstack([elite_u, us]), np.concatenate([elite_s, scores])
            order = np.argsort(-pool_s, kind="stable")[: ec.elites]
            elite_u, elite_s = pool_u[order], pool_s[order]
            mean = ec.keep * mean + (1 - ec.keep) * elite_u.mean(axis=0)
            std = np.maximum(ec.keep * std + (1 - ec.keep) * elite_u.std(axis=0), ec.min_std)
            best_scores.append(float(elite_s[0]))
            # Verify the best enclosing candidates with the caging test.
            cands = [i for i in np.argsort(-scores, kind="stable") if results[i].enclosed]
            cands = [i for i in cands if us[i].tobytes() not in verified][: ec.verify_top]
            if cands:
                verified.update(us[i].tobytes() for i in cands)
                for cand in self._verify(us[cands], scores[cands], rolled):
                    if best is None or (cand[0], cand[1]) > (best[0], best[1]):
                        best = cand
                rollouts += len(cands)
            if ec.stop_when_caged and best is not None and best[0] == 2:
                break  # caged: as good as it gets
        if best is None or best[0] == 0:
            # Nothing verified: report the best-scoring schedule ever seen (the top elite).
            if elite_u[0].tobytes() not in verified:
                cand = self._verify(elite_u[:1], elite_s[:1], rolled)[0]
                rollouts += 1
                best = cand if best is None or (cand[0], cand[1]) > (best[0], best[1]) else best
        assert best is not None
        _, _, u, res = best
        return ExpertResult(target, obj, u, self.curve(u, target), res, rollouts, tuple(best_scores))


class SolutionLibrary:
    """Parameters that grasped at earlier targets, offered as warm starts for nearby ones.

    Distances use |x| because a parameter vector means the mirror-image motion for a mirrored
    target (the near tendon is the one on the target's side).
    """

    def __init__(self) -> None:
        self.targets: list[tuple[float, float]] = []
        self.params: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self.targets)

    def add(self, target: tuple[float, float], u: np.ndarray) -> None:
        self.targets.append((float(target[0]), float(target[1])))
        self.params.append(np.asarray(u, dtype=float).copy())

    def nearest(self, target: tuple[float, float], k: int = 4) -> np.ndarray:
        """Up to k parameter vectors of the closest solved targets, nearest first, shape (≤k, 8)."""
        if not self.targets:
            return np.empty((0, N_PARAMS))
        t = np.array(self.targets)
        d = np.hypot(np.abs(t[:, 0]) - abs(target[0]), t[:, 1] - target[1])
        return np.array([self.params[i] for i in np.argsort(d, kind="stable")[:k]])
