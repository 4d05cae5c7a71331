"""The page's Train and Grasp tabs: train a policy, pick the one in use, grasp at the target (checked
in simulation first, or the paper's single open-loop sample), and Sample 100 with its plot.

A tab of the page (:class:`app.tab.TabHost`): ``AppUI`` builds it into its tab group, routes job updates to it and
lends it the notifications, the controls guard and the hold at the end of a sequence.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
from viser import uplot

from app.checks import RequestError
from app.jobs import ACTIVE
from app.plots import (
    SAMPLE_N,
    band_data,
    band_fills,
    band_series,
    check_line,
    check_table,
    links_phrase,
    loss_data,
    policy_label,
    sample_legend,
)
from app.policies import run_config_markdown
from app.train_presets import DEFAULT_PRESET, PRESETS, TrainPreset, basin_eta_text, duration_text, eta_text, grows_basin
from policy.basin_grow import missing
from policy.basins import BasinConfig, offsets
from sim.errors import SpiroflowError
from sim.limits import APP_ITERS, DEVICES, MAX_ITERS, MAX_NOISE_SCALE, MAX_VERIFY, MODELS, PAGE_VERIFY

if TYPE_CHECKING:
    from app.tab import TabHost


class PolicyTabs:
    """The Train and Grasp tabs' widgets and callbacks."""

    def __init__(self, ui: TabHost) -> None:
        self.ui, self.state, self.sim = ui, ui.state, ui.sim
        self._policy_ids: dict[str, str] = {}  # dropdown label -> policy id
        self._syncing_pick = False  # True while the panel itself sets the dropdown
        self._last_job_ui = 0.0  # when the training widgets were last updated (perf_counter s)
        self._sampling = threading.Lock()
        self._grasps = 0  # grasps started from this panel: each verdict names its number
        self._refreshing = threading.RLock()  # refresh_policy runs on the UI thread and on viser's
        self._probing = threading.Event()  # set while a thread times this machine's training steps

    def wire(self) -> None:
        """Connect the buttons and the dropdown (every callback behind the controls guard)."""
        guarded = self.ui.guarded
        for btn, fn in ((self.train_btn, self._train), (self.improve_btn, self._improve),
                        (self.cancel_btn, self.ui.cancel_job),
                        (self.grasp_btn, self._grasp), (self.sample_btn, self._sample)):
            btn.on_click(guarded(fn))
        self.policy_pick.on_update(guarded(self._pick_policy))
        self.preset.on_update(guarded(self._pick_preset))
        for w in (self.model, self.iters, self.device):
            w.on_update(lambda _: self.show_eta())
        self._pick_preset(None)
        self.config_btn.on_click(self._show_config)  # a look, so watchers may too

    def build_train(self, gui: Any) -> None:
        """The Train tab's widgets."""
        pol = self.state.policies.policy
        first = PRESETS[DEFAULT_PRESET if pol is not None and pol.net is not None else "custom"]
        self.preset = gui.add_dropdown("Preset", tuple(p.label for p in PRESETS.values()), initial_value=first.label,
                                       hint="what to train, with its cost on this machine; every run is then checked "
                                            "on fixed targets against the policy in use")
        self.eta_md = gui.add_markdown("")
        self.model = gui.add_dropdown("Model", MODELS, initial_value="light")
        self.iters = gui.add_number("Iterations", initial_value=APP_ITERS, min=1, max=MAX_ITERS, step=1)
        self.device = gui.add_dropdown("Device", DEVICES, initial_value="cpu",
                                       hint="where training runs: cpu, auto (a GPU if torch sees one) or cuda")
        self.exclude_bad = gui.add_checkbox("Leave out demos labelled bad", initial_value=True,
                                            hint="a teleop demo that did not grasp is labelled bad when it is saved; "
                                                 "relabel it in the Demos tab to train on it")
        self.train_btn = gui.add_button("Train", icon=viser.Icon.PLAYER_PLAY)
        self.improve_btn = gui.add_button("Improve from its own grasps", icon=viser.Icon.REFRESH,
                                          hint="at 50 new targets the policy in use plays 8 candidates (a basin policy: "
                                               "its 7 others only where its open-loop choice missed); grasps that verify "
                                               "become demos (a flow: learnt in a fine-tune); then the check")
        self.cancel_btn = gui.add_button("Cancel training", disabled=True)
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.train_md = gui.add_markdown("")
        self.loss_plot = gui.add_uplot((np.zeros(1), np.ones(1), np.ones(1)),
            (uplot.Series(label="step"), uplot.Series(label="training loss", stroke="black", width=1.5),
             uplot.Series(label="validation MSE", stroke="rgb(200,90,0)", width=2.0, dash=(6, 3))),
            title="training: flow-matching loss and validation MSE (log scale)",
            scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(distr=3)},
            axes=(uplot.Axis(label="optimiser step"), uplot.Axis(label="loss / MSE", size=60)),
            legend=uplot.Legend(show=True), padding=(18, 12, 0, 0), aspect=1.4, visible=False)

    def build_grasp(self, gui: Any) -> None:
        """The Grasp tab's widgets."""
        self.policy_pick = gui.add_dropdown("Policy in use", ("-",), hint="the default (basin replay), the shipped flow "
                                            "and every policy trained here; a new run is never put in use by itself")
        self.policy_md = gui.add_markdown("")
        self.config_btn = gui.add_button("Show its training config", icon=viser.Icon.FILE_DESCRIPTION,
                                         hint="every setting of the run that trained the policy in use, and its data")
        self.verify_on = gui.add_checkbox("Verify in simulation", initial_value=True,
                                          hint="sample N sequences, run them all in batch and execute the best "
                                               "live; off = the paper's single open-loop sample")
        self.verify_n = gui.add_number("Candidates N", initial_value=PAGE_VERIFY, min=1, max=MAX_VERIFY, step=1)
        self.steps = gui.add_number("Euler steps", initial_value=30, min=1, max=1000, step=1)
        self.noise = gui.add_number("Noise scale", initial_value=1.0, min=0.0, max=MAX_NOISE_SCALE, step=0.05,
                                    hint="std of a flow's starting noise (the default's draws past its 12 best "
                                         "demos): 1 = the trained prior, 0 = one deterministic sequence")
        self.grasp_btn = gui.add_button("Grasp", icon=viser.Icon.HAND_GRAB,
                                        hint="sample one force sequence for the target and run it live")
        self.sample_btn = gui.add_button(f"Sample {SAMPLE_N}", icon=viser.Icon.CHART_LINE,
                                         hint="sample 100 sequences, plot them and run them all in batch")
        self.sample_md = gui.add_markdown("")
        x0 = np.linspace(0, 1, 80)
        self.sample_plot = gui.add_uplot(tuple([x0] + [np.zeros(80)] * (2 * SAMPLE_N + 6)), band_series(),
            title=f"{SAMPLE_N} sampled tendon force sequences",
            scales={"x": uplot.Scale(time=False, auto=True)}, legend=uplot.Legend(show=False),
            axes=(uplot.Axis(label="t / T"), uplot.Axis(label="force [N]", size=50)), bands=band_fills(),
            padding=(14, 12, 0, 0), aspect=1.4, visible=False)
        self.sample_legend = gui.add_markdown("", visible=False)

    def refresh_policy(self) -> None:
        with self._refreshing:
            self._refresh_policy()

    def _refresh_policy(self) -> None:
        listed = self.state.policies.policy_list()
        labels = {e["id"]: policy_label(e) for e in listed["policies"]}
        self._policy_ids = {v: k for k, v in labels.items()}
        in_use = listed["in_use"]
        self._syncing_pick = True
        try:
            self.policy_pick.options = tuple(labels.values()) or ("-",)
            self.policy_pick.value = labels[in_use] if in_use in labels else self.policy_pick.options[0]
        finally:
            self._syncing_pick = False
        if hasattr(self, "preset") and self._chosen_preset().warm:
            self._pick_preset(None)  # a fine-tune's model and its estimate are the new policy in use's
        info = self.state.policies.policy_info
        if not info:
            self.policy_md.content = "**No policy in use yet.** Choose a model in the Train tab and press Train."
        else:
            self.policy_md.content = (f"**In use:** {info['label']}: {info['model']} ({info['params']:,} parameters). "
                                      f"{info['summary'][:1].upper()}{info['summary'][1:]}."
                                      + check_table(listed["policies"], in_use))

    def _show_config(self, event: Any) -> None:
        """The config of the policy in use, in a window on this browser only (a look, not a control)."""
        entry = self.state.policies.current
        if entry is None or event.client is None:
            return
        with event.client.gui.add_modal("Training config") as modal:
            event.client.gui.add_markdown(run_config_markdown(entry))
            event.client.gui.add_button("Close").on_click(lambda _: modal.close())

    def _pick_policy(self, event: Any) -> None:
        if self._syncing_pick or self.policy_pick.value not in self._policy_ids:
            return
        entry_id = self._policy_ids[self.policy_pick.value]
        if entry_id != self.state.policies.in_use:
            info = self.state.policies.select_policy(entry_id)
            self.ui.notify(event, "Policy in use", f"{info['label']}", color="green", seconds=3.0)

    def _chosen_preset(self) -> TrainPreset:
        return next((p for p in PRESETS.values() if p.label == self.preset.value), PRESETS["custom"])

    def _pick_preset(self, event: Any) -> None:
        """A preset fills in its model and iterations (and locks them); Custom frees them."""
        p = self._chosen_preset()
        custom = p.name == "custom"
        if not custom:
            pol = self.state.policies.policy
            model = p.model or (pol.meta.get("train_config", {}).get("model", pol.kind) if pol is not None else "light")
            if model in MODELS:
                self.model.value = model
            self.iters.value = p.iters or APP_ITERS
        self.model.disabled = self.iters.disabled = not custom
        self.show_eta()

    def _run_key(self) -> tuple[str, int, str]:
        """(model, patch, device) of the run the tab would start."""
        p = self._chosen_preset()
        pol = self.state.policies.policy
        patch = p.patch
        if p.warm and pol is not None:
            patch = int(pol.meta.get("train_config", {}).get("patch", patch))
        return str(self.model.value), patch, str(self.device.value)

    def show_eta(self) -> None:
        """The preset's cost: from this machine's seconds per step (timed in the background once)."""
        p, key = self._chosen_preset(), self._run_key()
        if key[0] == "nearest":
            self.eta_md.content = "nearest-demo replay: no training, ready in seconds"
            return
        if key[0] == "basin":
            pol = self.state.policies.policy
            grows = grows_basin(p, pol)
            n = missing(pol, self.state.dataset_path) if grows else len(self.state.data.demo_summaries())
            self.eta_md.content = basin_eta_text(n, len(offsets(BasinConfig())), self.state.jobs.check_s_per_rollout,
                                                 grows)
            return
        iters = int(self.iters.value)
        known = self.state.jobs.step_times.get(key)
        cs = self.state.check_set
        check_s = self.state.jobs.check_s_per_rollout
        check = (f" Then checked on {cs.n_band + cs.n_rval} fixed targets ({cs.rollouts} rollouts"
                 + (f", about {duration_text(check_s * cs.rollouts)}" if check_s else "") + ")." if cs else "")
        warm = " Starts from the policy in use's weights." if p.warm else ""
        self.eta_md.content = eta_text(iters, None if known is None else known.seconds(iters),
                                       "" if known is None else known.source) + "." + warm + check
        if known is None and not self._probing.is_set():
            self._probing.set()
            threading.Thread(target=self._probe, args=(key,), name="train-probe", daemon=True).start()

    def _probe(self, key: tuple[str, int, str]) -> None:
        try:
            self.state.jobs.step_times.probe(self.state.dataset_path, key)
        except Exception:  # a model without weights, a dataset too small to train on: no estimate, said plainly
            self.sim.events.post(setattr, self.eta_md, "content", "no time estimate for this model and dataset")
            return
        finally:
            self._probing.clear()
        self.sim.events.post(self.show_eta)

    def _train(self, event: Any) -> None:
        self.train_btn.disabled = self.improve_btn.disabled = True  # at once: starting (a dataset snapshot, loading torch) takes seconds
        self.train_md.content = "starting…"
        try:
            job = self.state.start_training(self._chosen_preset().name, str(self.model.value), int(self.iters.value),
                                            exclude_bad=bool(self.exclude_bad.value), device=str(self.device.value))
        except SpiroflowError:  # already running (409) or a bad setting: said as the refusal
            self.train_btn.disabled = self.improve_btn.disabled = False
            self.train_md.content = ""
            raise
        self.train_btn.disabled = True
        self.cancel_btn.disabled = False
        self.loss_plot.visible = True
        what = "fine-tuning the policy in use" if job.settings.get("fine_tune_of") else f"training {job.settings['model']}"
        mixed = f" (the working dataset and {job.settings['replayed']}, the policy's own)" if job.settings.get("replayed") else ""
        self.train_md.content = f"{job.id}: {what}, {job.total} iterations on {job.settings['n_train_demos']} demos{mixed}…"

    def _improve(self, event: Any) -> None:
        self.train_btn.disabled = self.improve_btn.disabled = True
        self.train_md.content = "starting…"
        try:
            job = self.state.start_improve()
        except SpiroflowError:
            self.train_btn.disabled = self.improve_btn.disabled = False
            self.train_md.content = ""
            raise
        self.cancel_btn.disabled = False
        cfg = job.settings["improve"]
        self.train_md.content = f"{job.id}: " + (
            f"its open-loop choice at {cfg['targets']} new targets, its {cfg['verify'] - 1} other candidates where "
            "that missed; the grasps found there become demos…" if cfg["adopt"] else
            f"{cfg['verify']} candidates at each of {cfg['targets']} new targets, then {cfg['iters']} fine-tuning steps…")

    def on_train_job(self, status: Any) -> None:
        now = time.perf_counter()
        final = status.state not in ACTIVE
        if not final and now - self._last_job_ui < 0.5:
            return  # the plot and bar update at 2 Hz, not per optimiser step
        self._last_job_ui = now
        self.progress.value = 100.0 * status.progress
        if status.phase == "checking" and not final:
            val = f" (val {status.val:.4f})" if status.val is not None else ""
            self.train_md.content = f"{status.id} **checking** on fixed targets: {status.step}/{status.total} rollouts{val}"
        elif status.phase not in ("", "training") and not final:  # an improve job's phases
            self.train_md.content = f"{status.id} **{status.phase}**: {status.step}/{status.total}"
        else:
            eta = f", ETA {status.eta_s:.0f} s" if status.eta_s else ""
            val = f", val {status.val:.4f}" if status.val is not None else ""
            loss = f" loss {status.loss:.4f}" if status.loss is not None and np.isfinite(status.loss) else ""
            self.train_md.content = f"{status.id} **{status.state}**: {_counted(status)}{loss}{val}{eta}"
        if status.history and status.phase != "checking":
            h = np.asarray(status.history, dtype=float)
            self.loss_plot.data = loss_data(h, np.asarray(status.val_history, dtype=float).reshape(-1, 2))
        if final:
            self.train_btn.disabled = self.improve_btn.disabled = False
            self.cancel_btn.disabled = True
            self._job_verdict(status)
            self.show_eta()

    def _job_verdict(self, status: Any) -> None:
        """The finished job's notification: its check against the policy in use, and a warning when worse."""
        if status.state == "failed":
            self.ui.notify(None, "Training failed", status.error or "", color="red")
            return
        if status.check is not None:
            self.train_md.content += "  \n" + check_line(status.check, status.reference)
        if status.warning:
            self.ui.notify(None, f"{status.id} is worse than the policy in use", status.warning, color="orange",
                           seconds=15.0)
        else:
            what = "Improving" if status.kind == "improve" else "Training"
            self.ui.notify(None, f"{what} {status.state}", f"{status.id}: {_counted(status)}", color="green")

    def _grasp(self, event: Any) -> None:
        """Sample N candidates and run them in batch; the arm starts live on the first one that
        grasps in simulation while the rest go on being counted (a person waits for motion, not for
        the count). None grasps: the one with the most links in contact is shown, as it is."""
        from policy.verify import grasp_rank  # torch comes with it: not at the page's start

        if self.sim.recording:  # checked before the candidates are drawn: a grasp would end the recording
            raise RequestError("a recording is running: press Stop first (a grasp would end it)", 409)
        n = int(self.verify_n.value) if self.verify_on.value else 1
        o, s = self.state.policies.sample(self.sim.target, n, int(self.steps.value), seed=int(time.time()) % 100000,
                                 noise_scale=float(self.noise.value))
        self._grasps += 1
        number, f_max = self._grasps, self.state.cfg.f_max_n
        live: dict[str, Any] = {"head": "", "verdict": ""}

        def show() -> None:
            self.sample_md.content = live["head"] + live["verdict"]

        def done(res: Any) -> None:  # on the UI thread, when the live run's hold ends
            verdict = "grasped" if res.enclosed else "did not grasp"
            live["verdict"] = (f"Grasp {number} at ({o[0]:.3f}, {o[1]:.3f}) m: **{verdict}** "
                               f"({links_phrase(res.links_in_contact)} in contact)")
            show()
            self.ui.notify(None, "Grasp " + ("succeeded" if res.enclosed else "failed"), self.sample_md.content,
                           color="green" if res.enclosed else "orange")
            self.ui.hold_sequence_end()

        def play(i: int) -> None:
            live["playing"] = i
            duration = float(s.durations[i])
            live["verdict"] = f"Grasp {number}: executing a {duration:.2f} s sequence live…"
            self.sim.play(s.curve(i, f_max), duration, on_done=done)
            show()

        if n == 1:
            play(0)
            return
        live["head"] = f"checking {n} sampled sequences in simulation… "
        show()

        def on_result(i: int, r: Any) -> None:  # as each candidate's batch rollout ends
            if r.enclosed and "playing" not in live:
                live["head"] = f"candidate {i + 1} grasps in simulation: executing it while the others are checked. "
                play(i)

        results = self.state.policies.execute(o, s, check_cage=False, on_result=on_result)
        k = sum(r.enclosed for r in results)
        touching = sum(r.links_in_contact > 0 for r in results)
        if k:
            live["head"] = f"{k} of {n} grasp in simulation; executing the first that did (candidate {live['playing'] + 1}). "
        elif touching:
            live["head"] = (f"none of {n} grasp in simulation ({touching} touch the object); executing the one with "
                            "the most links in contact. ")
        else:
            live["head"] = (f"none of {n} sampled sequences even touches the object in simulation: this target is "
                            "likely out of the policy's reach; executing one of them to show it. ")
        if "playing" in live:
            show()
        else:
            play(max(range(n), key=lambda i: grasp_rank(results[i])))

    def _sample(self, event: Any) -> None:
        if not self._sampling.acquire(blocking=False):
            raise RequestError("a batch of samples is already running", 409)
        try:
            o, s = self.state.policies.sample(self.sim.target, SAMPLE_N, int(self.steps.value), seed=0,
                                     noise_scale=float(self.noise.value))
            self.sample_plot.series = band_series()
            self.sample_plot.data = band_data(s.forces)
            self.sample_plot.visible = True
            self.sample_legend.content, self.sample_legend.visible = sample_legend(None), True
            self.sample_md.content = f"{SAMPLE_N} samples at ({o[0]:.3f}, {o[1]:.3f}) m; executing them in batch…"
            # Success is `enclosed`; the caging pull test would double the wait for 100 rollouts.
            results = self.state.policies.execute(o, s, check_cage=False)
            grasped = np.array([r.enclosed for r in results])
            k = int(grasped.sum())
            self.sample_plot.series = band_series(grasped)
            self.sample_plot.title = f"{SAMPLE_N} sampled tendon force sequences: {k} of {SAMPLE_N} grasp"
            self.sample_legend.content = sample_legend(k)
            t = s.durations
            self.sample_md.content = (f"**{k}/{SAMPLE_N} grasp** at ({o[0]:.3f}, {o[1]:.3f}) m; durations "
                                      f"{t.min():.2f}–{t.max():.2f} s")
            self.ui.notify(event, "Sampled", f"{k} of {SAMPLE_N} sampled sequences grasp", color="green")
        finally:
            self._sampling.release()


def _counted(status: Any) -> str:
    """A job's count: optimiser steps, the rollouts that measure a basin run, or what a finished
    improving job kept (the steps of its last phase would say nothing of it)."""
    if status.kind == "improve" and (rounds := status.settings.get("rounds")):
        kept = sum(int(r["kept"]) for r in rounds)
        return f"{len(rounds)} round{'s' * (len(rounds) > 1)}, kept {kept} verified grasps, {rounds[-1]['demos']} demos"
    if status.settings.get("model") == "basin":
        return f"{status.step}/{status.total} rollouts"
    return f"step {status.step}/{status.total}"
