"""The viser control panel: teleoperation, recording, target placement, demos, policy and download.

The GUI is shared by every connected browser (all see the same sliders, plots and status); one
browser at a time holds the controls (``AppState.controls``). A change from a watcher is undone
and answered with a notification, so a second browser cannot move the arm. Callbacks run on
viser's thread pool; they only call ``AppState``/``LiveSim`` methods, which take the locks.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import viser
from viser import uplot

from app.checks import MAX_EXTEND, RequestError
from app.jobs import ACTIVE
from app.live import Frame
from app.plots import SAMPLE_N, band_data, band_fills, band_series, loss_data, policy_label, sample_legend
from app.scene import SceneView, table_point
from app.state import AppState
from sim.config import SHAPES
from sim.errors import SpiroflowError
from sim.limits import APP_ITERS, MAX_ITERS, MAX_NOISE_SCALE, MAX_VERIFY, MODELS, PAGE_VERIFY

STATUS_HZ = 5.0
TABLE_ROWS = 12
"""Demos per page of the Demos tab's table."""
HOWTO = """1. **Teleop**: move the two tendon sliders; the arm uncurls and curls.
2. **Place the object**: click on the table (or type x, z and press Place target). The green area is
   R_val, the workspace where a target may lie; the orange strip is the training band, where the
   30 shipped demonstrations are (30–32.5 cm from the base, within 42° of straight ahead).
3. **Record → Stop → Save** a demonstration: the arm starts from rest; wrap the cylinder, stop, save.
4. **Train** a policy on the demos (Train tab), then pick the one to use (Grasp tab).
5. **Grasp** at the target: with *verify in simulation* on, the page checks N sampled force
   sequences first and executes the best one live. **Sample 100** plots the policy's distribution."""
SLIDER_STEP_N = 0.05
"""Resolution of the force sliders [N]."""
class AppUI:
    """Builds the panel on a viser server and keeps it in sync with the app state."""

    def __init__(self, server: viser.ViserServer, state: AppState) -> None:
        self.server = server
        self.state = state
        self.sim = state.sim
        self.gui = server.gui
        self.scene_view = SceneView(server, self.sim.env, state.cfg.workspace)
        self._last_status = 0.0
        self._sampling = threading.Lock()
        self._names: dict[int, str] = {}
        self._n_browsers = 0  # browsers that have connected so far
        self._shown_demo: str | None = None  # the Demo dropdown's selection, as the panel last set or saw it
        self._select_demo: str | None = None  # select this demo at the next refresh (the one just saved)
        self._demo_names: tuple[str, ...] = ()
        self._syncing_demo = False  # True while the panel itself sets the dropdown
        self._policy_ids: dict[str, str] = {}  # dropdown label -> policy id
        self._syncing_pick = False  # True while the panel itself sets the dropdown
        self._last_job_ui = 0.0  # when the training widgets were last updated (perf_counter s)
        self._build()
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        server.scene.on_click()(self._click)
        state.listeners.append(self)
        self.sim.add_listener(self._frame)
        self.scene_view.update(self.sim.frame())

    # -- layout ------------------------------------------------------------------------------------
    def _build(self) -> None:
        gui = self.gui
        gui.configure_theme(titlebar_content=None, dark_mode=False)
        self.status = gui.add_markdown("starting…")
        self.holder_md = gui.add_markdown("**Controls:** free")
        with gui.add_folder("Controls holder", expand_by_default=True):
            self.take_btn = gui.add_button("Take controls", icon=viser.Icon.HAND_GRAB)
            self.release_btn = gui.add_button("Release controls")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Teleop", viser.Icon.HAND_FINGER):
            self._build_teleop(gui)
        with tabs.add_tab("Demos", viser.Icon.DATABASE):
            self._build_demos(gui)
        with tabs.add_tab("Train", viser.Icon.BRAIN):
            self._build_train(gui)
        with tabs.add_tab("Grasp", viser.Icon.HAND_GRAB):
            self._build_grasp(gui)
        self._wire()
        self._refresh_demos()
        self._refresh_policy()

    def _build_teleop(self, gui: Any) -> None:
        """The Teleop tab's widgets."""
        fmax = self.state.cfg.f_max_n
        self.f_left = gui.add_slider("Left tendon [N]", min=0.0, max=fmax, step=SLIDER_STEP_N, initial_value=0.0,
                                     hint="tension of tL, on the -x side: curls the arm toward -x")
        self.f_right = gui.add_slider("Right tendon [N]", min=0.0, max=fmax, step=SLIDER_STEP_N, initial_value=0.0,
                                      hint="tension of tR, on the +x side: curls the arm toward +x")
        self.reset_btn = gui.add_button("Reset", icon=viser.Icon.REFRESH, hint="arm back to rest, forces to 0")
        self.record_btn = gui.add_button("Record", icon=viser.Icon.PLAYER_RECORD, color="red",
                                         hint="reset the arm to rest and record the forces from now")
        self.stop_btn = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP, disabled=True)
        self.save_btn = gui.add_button("Save", icon=viser.Icon.DEVICE_FLOPPY, disabled=True, color="green")
        self.discard_btn = gui.add_button("Discard", icon=viser.Icon.TRASH, disabled=True)
        self.record_md = gui.add_markdown("")
        with gui.add_folder("Target and object"):
            x, z = self.sim.target
            self.target_x = gui.add_number("Target x [m]", initial_value=round(x, 4), step=0.001)
            self.target_z = gui.add_number("Target z [m]", initial_value=round(z, 4), step=0.001)
            self.place_btn = gui.add_button("Place target", hint="or click on the table")
            self.shape = gui.add_dropdown("Object shape", SHAPES, initial_value=self.sim.obj.shape)
            self.size_mm = gui.add_number("Object size [mm]", initial_value=self.sim.obj.size_m * 1000,
                                          min=10.0, max=80.0, step=1.0)

    def _build_demos(self, gui: Any) -> None:
        """The Demos tab's widgets."""
        self.demos_md = gui.add_markdown("")
        self.demo_page = gui.add_number("Table page", initial_value=1, min=1, max=1, step=1)
        self.demo_pick = gui.add_dropdown("Demo", ("-",))
        self.replay_btn = gui.add_button("Replay", icon=viser.Icon.PLAYER_PLAY)
        self.delete_btn = gui.add_button("Delete", icon=viser.Icon.TRASH, color="red")
        self.download_btn = gui.add_button("Download dataset", icon=viser.Icon.DOWNLOAD)
        self.upload_btn = gui.add_upload_button("Upload dataset", icon=viser.Icon.UPLOAD, mime_type=".h5")
        with gui.add_folder("Grow the data where the policy fails"):
            self.extend_n = gui.add_number("Expert demos to add", initial_value=10, min=1, max=MAX_EXTEND, step=1)
            self.extend_btn = gui.add_button("Add demos where it fails", icon=viser.Icon.PLUS,
                                             hint="try the policy in use over the workspace; the expert "
                                                  "demonstrator solves K of the targets it missed (~15 s each)")
            self.extend_cancel_btn = gui.add_button("Cancel adding", disabled=True)
            self.extend_progress = gui.add_progress_bar(0.0, animated=False)
            self.extend_md = gui.add_markdown("")

    def _build_train(self, gui: Any) -> None:
        """The Train tab's widgets."""
        self.model = gui.add_dropdown("Model", MODELS, initial_value="light")
        self.iters = gui.add_number("Iterations", initial_value=APP_ITERS, min=1, max=MAX_ITERS, step=1)
        self.train_btn = gui.add_button("Train", icon=viser.Icon.PLAYER_PLAY)
        self.cancel_btn = gui.add_button("Cancel training", disabled=True)
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.train_md = gui.add_markdown("")
        self.loss_plot = gui.add_uplot(
            (np.zeros(1), np.ones(1), np.ones(1)),
            (uplot.Series(label="step"), uplot.Series(label="training loss", stroke="black", width=1.5),
             uplot.Series(label="validation MSE", stroke="rgb(200,90,0)", width=2.0, dash=(6, 3))),
            title="training: flow-matching loss and validation MSE (log scale)",
            scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(distr=3)},
            axes=(uplot.Axis(label="optimiser step"), uplot.Axis(label="loss / MSE", size=60)),
            legend=uplot.Legend(show=True), padding=(18, 12, 0, 0), aspect=1.4, visible=False,
        )

    def _build_grasp(self, gui: Any) -> None:
        """The Grasp tab's widgets."""
        self.policy_pick = gui.add_dropdown("Policy in use", ("-",), hint="the shipped default and every policy "
                                            "trained here; a new run is listed, never put in use by itself")
        self.policy_md = gui.add_markdown("")
        self.verify_on = gui.add_checkbox("Verify in simulation", initial_value=True,
                                          hint="sample N sequences, run them all in batch and execute the best "
                                               "live; off = the paper's single open-loop sample")
        self.verify_n = gui.add_number("Candidates N", initial_value=PAGE_VERIFY, min=1, max=MAX_VERIFY, step=1)
        self.steps = gui.add_number("Euler steps", initial_value=30, min=1, max=1000, step=1)
        self.noise = gui.add_number("Noise scale", initial_value=1.0, min=0.0, max=MAX_NOISE_SCALE, step=0.05,
                                    hint="std of the starting noise: 1 = the trained prior, "
                                         "0 = one deterministic sequence (grasps more often, docs/policy.md)")
        self.grasp_btn = gui.add_button("Grasp", icon=viser.Icon.HAND_GRAB,
                                        hint="sample one force sequence for the target and run it live")
        self.sample_btn = gui.add_button(f"Sample {SAMPLE_N}", icon=viser.Icon.CHART_LINE,
                                         hint="sample 100 sequences, plot them and run them all in batch")
        self.sample_md = gui.add_markdown("")
        x0 = np.linspace(0, 1, 80)
        self.sample_plot = gui.add_uplot(
            tuple([x0] + [np.zeros(80)] * (2 * SAMPLE_N + 6)), band_series(),
            title=f"{SAMPLE_N} sampled tendon force sequences",
            scales={"x": uplot.Scale(time=False, auto=True)}, legend=uplot.Legend(show=False),
            axes=(uplot.Axis(label="t / T"), uplot.Axis(label="force [N]", size=50)), bands=band_fills(),
            padding=(14, 12, 0, 0), aspect=1.4, visible=False,
        )
        self.sample_legend = gui.add_markdown("", visible=False)

    def _wire(self) -> None:
        self.f_left.on_update(self._force_changed)
        self.f_right.on_update(self._force_changed)
        self.take_btn.on_click(self._take)
        self.release_btn.on_click(self._release)
        for btn, fn in ((self.reset_btn, self._reset), (self.record_btn, self._record), (self.stop_btn, self._stop),
                        (self.save_btn, self._save), (self.discard_btn, self._discard),
                        (self.place_btn, self._place), (self.replay_btn, self._replay),
                        (self.delete_btn, self._delete), (self.download_btn, self._download),
                        (self.train_btn, self._train), (self.cancel_btn, self._cancel_train),
                        (self.grasp_btn, self._grasp), (self.sample_btn, self._sample),
                        (self.extend_btn, self._extend), (self.extend_cancel_btn, self._cancel_train)):
            btn.on_click(self._guarded(fn))
        self.shape.on_update(self._guarded(self._object))
        self.size_mm.on_update(self._guarded(self._object))
        self.upload_btn.on_upload(self._guarded(self._upload))
        self.policy_pick.on_update(self._guarded(self._pick_policy))
        self.demo_pick.on_update(self._demo_picked)
        self.demo_page.on_update(lambda _: self._refresh_demos())

    # -- clients and the controls ---------------------------------------------------------------------
    def _connect(self, client: viser.ClientHandle) -> None:
        self._n_browsers += 1  # people count from 1
        self._names[client.client_id] = f"browser #{self._n_browsers}"
        if self.state.controls.claim(client.client_id):
            client.add_notification("You hold the controls", "Other browsers that open this page can watch.",
                                    auto_close_seconds=4.0)
        else:
            client.add_notification("Watching", f"{self._holder_name()} holds the controls.", auto_close_seconds=6.0)
        client.gui.add_markdown(f"You are **{self._names[client.client_id]}**.", order=-2)
        self._add_howto(client)
        self._refresh_holder()

    def _add_howto(self, client: viser.ClientHandle) -> None:
        """A short how-to for this browser only, until it is dismissed."""
        folder = client.gui.add_folder("How to use this page", order=-1)
        with folder:
            client.gui.add_markdown(HOWTO)
            got_it = client.gui.add_button("Got it, hide this")

        @got_it.on_click
        def _(_: Any) -> None:
            folder.remove()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        self.state.controls.release(client.client_id)
        self._names.pop(client.client_id, None)
        self._refresh_holder()

    def _holder_name(self) -> str:
        h = self.state.controls.holder
        return "nobody" if h is None else self._names.get(h, f"browser #{h}")

    def _refresh_holder(self) -> None:
        h = self.state.controls.holder
        self.holder_md.content = "**Controls:** free (Take controls)" if h is None else \
            f"**Controls:** held by {self._holder_name()}"

    def _allowed(self, event: Any) -> bool:
        """True if the event may act: from the server itself or from the browser holding the controls."""
        if event.client is None:
            return True
        if self.state.controls.claim(event.client_id):
            self._refresh_holder()
            return True
        event.client.add_notification("Controls are taken", f"{self._holder_name()} holds the controls; you can watch.",
                                      color="yellow", auto_close_seconds=5.0)
        return False

    def _guarded(self, fn):
        def run(event: Any) -> None:
            if not self._allowed(event):
                return
            try:
                fn(event)
            except SpiroflowError as e:
                self._notify(event, "Refused", e.detail, color="red")
        return run

    def _notify(self, event: Any, title: str, body: str, color: Any = None, seconds: float = 6.0) -> None:
        clients = [event.client] if event is not None and event.client is not None else list(
            self.server.get_clients().values())
        body = body.replace("**", "").replace("`", "")  # notifications show text as it is, not Markdown
        for c in clients:
            c.add_notification(title, body, color=color, auto_close_seconds=seconds)

    def _take(self, event: Any) -> None:
        if self._allowed(event):
            event.client.add_notification("You hold the controls", "", auto_close_seconds=3.0)

    def _release(self, event: Any) -> None:
        if event.client is not None:
            self.state.controls.release(event.client_id)
            self._refresh_holder()

    # -- teleop ----------------------------------------------------------------------------------------
    def _force_changed(self, event: Any) -> None:
        if not self._allowed(event):
            f = self.sim.forces  # undo the watcher's change on every browser
            self.f_left.value, self.f_right.value = float(f[0]), float(f[1])
            return
        fmax = self.state.cfg.f_max_n
        typed = np.array([self.f_left.value, self.f_right.value], dtype=float)
        f = np.clip(np.nan_to_num(typed, nan=0.0), 0.0, fmax)
        if not np.array_equal(f, typed):
            # A typed value beyond the slider's range: the arm gets the clamped force and the box shows it.
            self._set_sliders(f)
            self._notify(event, "Force limited", f"tendon forces are 0–{fmax:g} N; typed ({typed[0]:g}, {typed[1]:g}) N, "
                         f"applied ({f[0]:g}, {f[1]:g}) N", color="yellow", seconds=4.0)
        self.sim.set_forces(f)

    def _set_sliders(self, forces: np.ndarray) -> None:
        self.f_left.value, self.f_right.value = float(forces[0]), float(forces[1])

    def _hold_sequence_end(self) -> None:
        """After a Grasp or a Replay the arm stays under the sequence's last forces (so the grasp
        stays visible), rounded to the sliders' step, and the sliders show exactly those forces."""
        f = np.clip(np.round(self.sim.forces / SLIDER_STEP_N) * SLIDER_STEP_N, 0.0, self.state.cfg.f_max_n)
        f = np.round(f, 2)  # 0.05-multiples without float noise, as the slider shows them
        self.sim.set_forces(f)
        self._set_sliders(f)

    def _reset(self, event: Any) -> None:
        self.sim.reset()
        self._set_sliders(np.zeros(2))
        self._recording_buttons()

    def _record(self, event: Any) -> None:
        self.state.set_pending(None)
        self.sim.start_recording()
        self._recording_buttons()
        self._notify(event, "Recording", "the arm is back at rest; drive the sliders, then press Stop", seconds=3.0)

    def _stop(self, event: Any) -> None:
        out = self.sim.stop_recording()
        if out is None:
            self._notify(event, "Too short", "a demo needs at least two samples (40 ms)", color="yellow")
        else:
            self.state.set_pending(out)
            demo, res = out
            verdict = "encloses the object" if res.enclosed else "does not enclose the object"
            self.record_md.content = (f"Recorded **{demo.duration_s:.2f} s** at target ({demo.target[0]:.3f}, "
                                      f"{demo.target[1]:.3f}) m: {verdict} ({res.links_in_contact} links). "
                                      "Save or Discard.")
        self._recording_buttons()

    def _save(self, event: Any) -> None:
        pending = self.state.pending
        encloses = pending is None or pending[1].enclosed
        name, count = self.state.save_pending()
        self._select_demo = name
        self._refresh_demos()
        note = "" if encloses else " It does not enclose the object: delete it if it should not teach the policy."
        self.record_md.content = f"Saved **{name}**; the dataset has **{count}** demos.{note}"
        self._notify(event, "Demo saved", f"{name} saved; the dataset now has {count} demos.{note}",
                     color="green" if encloses else "yellow", seconds=6.0 if encloses else 10.0)
        self._recording_buttons()

    def _discard(self, event: Any) -> None:
        self.state.set_pending(None)
        self.record_md.content = ""  # a notification to this browser, not a line every later browser sees
        self._notify(event, "Recording discarded", "nothing was saved", seconds=3.0)
        self._recording_buttons()

    def _recording_buttons(self) -> None:
        rec, pending = self.sim.recording, self.state.pending is not None
        self.record_btn.disabled = rec
        self.stop_btn.disabled = not rec
        self.save_btn.disabled = self.discard_btn.disabled = not pending

    # -- target ----------------------------------------------------------------------------------------
    def _click(self, event: viser.SceneClickEvent) -> None:
        if not self._allowed(event):
            return
        p = table_point(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
        if p is None:
            return
        self._move_target(event, p)

    def _place(self, event: Any) -> None:
        self._move_target(event, (self.target_x.value, self.target_z.value))

    def _move_target(self, event: Any, xz: Any) -> None:
        if self.sim.recording:
            raise RequestError("stop the recording before moving the target")
        try:
            o = self.state.target(xz)
        except RequestError:
            x, z = self.sim.target
            self.target_x.value, self.target_z.value = round(x, 4), round(z, 4)  # back to where the object is
            try:
                shown = f"({float(xz[0]):.3f}, {float(xz[1]):.3f}) m is"
            except (TypeError, ValueError, IndexError):
                shown = "that is"
            self._notify(event, "Target refused", f"{shown} outside the workspace: {self.state.cfg.workspace.in_words()}. "
                         f"The object stays at ({x:.3f}, {z:.3f}) m.", color="red", seconds=8.0)
            return
        self.sim.reset(target=o)
        self._set_sliders(np.zeros(2))
        self.target_x.value, self.target_z.value = round(o[0], 4), round(o[1], 4)
        self._notify(event, "Target placed", f"object at ({o[0]:.3f}, {o[1]:.3f}) m", seconds=2.5)

    def _object(self, event: Any) -> None:
        if event.client is None:
            return
        obj = self.state.object_spec(self.shape.value, self.size_mm.value / 1000.0)
        self.sim.reset(obj=obj)

    # -- demos -----------------------------------------------------------------------------------------
    def on_dataset(self) -> None:
        self._refresh_demos()

    def _refresh_demos(self) -> None:
        rows = self.state.demo_summaries()
        names = tuple(r["name"] for r in rows) or ("-",)
        pages = max(1, -(-len(rows) // TABLE_ROWS))
        self.demo_page.max = pages
        page = min(max(1, int(self.demo_page.value)), pages)
        # The selection: the demo just saved, else the one selected before (kept across a delete
        # of another demo), else the neighbour of a deleted one.
        prev, wanted = self._shown_demo, self._select_demo
        self._select_demo = None
        if wanted in names:
            pick = wanted
        elif prev in names:
            pick = prev
        else:
            old = self._demo_names
            i = old.index(prev) if prev in old else len(names) - 1
            pick = names[min(i, len(names) - 1)]
        self._demo_names = names
        if wanted in names:
            page = names.index(wanted) // TABLE_ROWS + 1
        self.demo_page.value = page
        ok = sum(r["success"] for r in rows)
        lines = [f"**{len(rows)} demos** in `{self.state.dataset_path.name}` ({ok} enclose the object)", "",
                 "| demo | source | target (x, z) m | T s | ok |", "|---|---|---|---|---|"]
        shown = rows[(page - 1) * TABLE_ROWS : page * TABLE_ROWS]
        lines += [f"| {r['name']} | {r['source']} | {r['target'][0]:.3f}, {r['target'][1]:.3f} | "
                  f"{r['duration_s']:.2f} | {'yes' if r['success'] else 'no'} |" for r in shown]
        if pages > 1:
            lines.append(f"\npage {page} of {pages} (set the table page below; the Demo list holds every demo)")
        self.demos_md.content = "\n".join(lines)
        self._syncing_demo = True
        try:
            self.demo_pick.options = names
            if pick is not None:
                self.demo_pick.value = pick
        finally:
            self._syncing_demo = False
        self._shown_demo = pick

    def _demo_picked(self, _: Any) -> None:
        if not self._syncing_demo:
            self._shown_demo = self.demo_pick.value

    def _replay(self, event: Any) -> None:
        demo = self.state.demo(self.demo_pick.value)
        def done() -> None:
            self._hold_sequence_end()
            self._notify(None, "Replay done", f"{demo.name}; the sliders show the forces the arm is now under",
                         seconds=3.0)

        self.sim.replay(demo, on_done=done)
        self.target_x.value, self.target_z.value = round(demo.target[0], 4), round(demo.target[1], 4)

    def _delete(self, event: Any) -> None:
        name = self.demo_pick.value
        self.state.demo(name)  # refuse unknown names before asking
        with event.client.gui.add_modal(f"Delete {name}?") as modal:
            event.client.gui.add_markdown(f"This removes **{name}** from `{self.state.dataset_path.name}`.")
            yes = event.client.gui.add_button("Delete", color="red")
            no = event.client.gui.add_button("Cancel")

            @yes.on_click
            def _(_: Any) -> None:
                modal.close()
                count = self.state.delete_demo(name)
                self._notify(event, "Demo deleted", f"{name} deleted; {count} demos left.")

            @no.on_click
            def _(_: Any) -> None:
                modal.close()

    def _download(self, event: Any) -> None:
        event.client.send_file_download(self.state.dataset_path.name, self.state.dataset_bytes(), save_immediately=True)

    def _upload(self, event: Any) -> None:
        f = event.target.value
        count = self.state.upload(f.content, f.name)
        self._notify(event, "Dataset loaded", f"{f.name}: {count} demos; it is now the current dataset.", color="green")

    # -- policy ----------------------------------------------------------------------------------------
    def on_policy(self) -> None:
        self._refresh_policy()

    def _refresh_policy(self) -> None:
        listed = self.state.policy_list()
        labels = {e["id"]: policy_label(e) for e in listed["policies"]}
        self._policy_ids = {v: k for k, v in labels.items()}
        in_use = listed["in_use"]
        self._syncing_pick = True
        try:
            self.policy_pick.options = tuple(labels.values()) or ("-",)
            self.policy_pick.value = labels[in_use] if in_use in labels else self.policy_pick.options[0]
        finally:
            self._syncing_pick = False
        info = self.state.policy_info
        if not info:
            self.policy_md.content = "**No policy in use yet.** Choose a model in the Train tab and press Train."
        else:
            self.policy_md.content = (f"**In use:** {info['label']}: {info['model']} ({info['params']:,} parameters). "
                                      f"{info['summary'][:1].upper()}{info['summary'][1:]}.")

    def _pick_policy(self, event: Any) -> None:
        if self._syncing_pick or self.policy_pick.value not in self._policy_ids:
            return
        entry_id = self._policy_ids[self.policy_pick.value]
        if entry_id != self.state.policies.in_use:
            info = self.state.select_policy(entry_id)
            self._notify(event, "Policy in use", f"{info['label']}", color="green", seconds=3.0)

    def _train(self, event: Any) -> None:
        self.train_btn.disabled = True  # at once: starting (a dataset snapshot, loading torch) takes seconds
        self.train_md.content = "starting…"
        try:
            job = self.state.jobs.start_training(self.state.dataset_path, self.model.value, int(self.iters.value))
        except SpiroflowError:  # already running (409) or a bad setting: said as the refusal
            self.train_btn.disabled = False
            self.train_md.content = ""
            raise
        self.train_btn.disabled = True
        self.cancel_btn.disabled = False
        self.loss_plot.visible = True
        self.train_md.content = f"training {job.id}: {job.settings['model']}, {job.total} iterations…"

    def _cancel_train(self, event: Any) -> None:
        job = self.state.jobs.running()
        if job is not None:
            self.state.jobs.cancel(job.id)

    def _extend(self, event: Any) -> None:
        job = self.state.start_extend(int(self.extend_n.value))
        self.extend_btn.disabled = True
        self.extend_cancel_btn.disabled = False
        self.extend_md.content = f"{job.id}: trying the policy over the workspace, then the expert adds {job.total} demos…"

    def _extend_update(self, status: Any, final: bool) -> None:
        self.extend_progress.value = 100.0 * status.progress
        eta = f", ETA {status.eta_s:.0f} s" if status.eta_s else ""
        self.extend_md.content = f"{status.id} **{status.state}**: {status.step} of {status.total} demos added{eta}"
        if final:
            self.extend_btn.disabled = False
            self.extend_cancel_btn.disabled = True
            if status.state == "failed":
                self._notify(None, "Adding demos failed", status.error or "", color="red")
            else:
                self._notify(None, f"Adding demos {status.state}", f"{status.step} expert demos added to the dataset",
                             color="green")

    def on_job(self, status: Any) -> None:
        now = time.perf_counter()
        final = status.state not in ACTIVE
        if status.kind == "extend":
            self._extend_update(status, final)
            return
        if not final and now - self._last_job_ui < 0.5:
            return  # the plot and bar update at 2 Hz, not per optimiser step
        self._last_job_ui = now
        self.progress.value = 100.0 * status.progress
        eta = f", ETA {status.eta_s:.0f} s" if status.eta_s else ""
        val = f", val {status.val:.4f}" if status.val is not None else ""
        loss = f"loss {status.loss:.4f}" if status.loss is not None else ""
        self.train_md.content = f"{status.id} **{status.state}**: step {status.step}/{status.total} {loss}{val}{eta}"
        if status.history:
            h = np.asarray(status.history, dtype=float)
            self.loss_plot.data = loss_data(h, np.asarray(status.val_history, dtype=float).reshape(-1, 2))
        if final:
            self.train_btn.disabled = False
            self.cancel_btn.disabled = True
            if status.state == "failed":
                self._notify(None, "Training failed", status.error or "", color="red")
            else:
                self._notify(None, f"Training {status.state}", f"{status.id}: step {status.step}", color="green")

    def _grasp(self, event: Any) -> None:
        n_verify = int(self.verify_n.value) if self.verify_on.value else 1
        seed = int(time.time()) % 100000
        head = ""
        if n_verify > 1:
            self.sample_md.content = f"checking {n_verify} sampled sequences in simulation…"
            o, v = self.state.verified(self.sim.target, 1, n_verify, int(self.steps.value), seed,
                                       float(self.noise.value))
            s, k = v.samples, int(v.grasped[0])
            head = (f"{k} of {n_verify} grasp in simulation; executing the best. " if k else
                    f"none of {n_verify} grasp in simulation; executing the closest one. ")
        else:
            o, s = self.state.sample(self.sim.target, 1, int(self.steps.value), seed=seed,
                                     noise_scale=float(self.noise.value))
        curve, duration = s.curve(0, self.state.cfg.f_max_n), float(s.durations[0])

        def done(res: Any) -> None:
            verdict = "grasped" if res.enclosed else "did not grasp"
            self.sample_md.content = (f"{head}Grasp at ({o[0]:.3f}, {o[1]:.3f}) m: **{verdict}** "
                                      f"({res.links_in_contact} links in contact)")
            self._notify(None, "Grasp " + ("succeeded" if res.enclosed else "failed"), self.sample_md.content,
                         color="green" if res.enclosed else "orange")
            self._hold_sequence_end()

        self.sim.play(curve, duration, on_done=done)
        self.sample_md.content = f"{head}executing a {duration:.2f} s sequence live…"

    def _sample(self, event: Any) -> None:
        if not self._sampling.acquire(blocking=False):
            raise RequestError("a batch of samples is already running", 409)
        try:
            o, s = self.state.sample(self.sim.target, SAMPLE_N, int(self.steps.value), seed=0,
                                     noise_scale=float(self.noise.value))
            self.sample_plot.series = band_series()
            self.sample_plot.data = band_data(s.forces)
            self.sample_plot.visible = True
            self.sample_legend.content, self.sample_legend.visible = sample_legend(None), True
            self.sample_md.content = f"{SAMPLE_N} samples at ({o[0]:.3f}, {o[1]:.3f}) m; executing them in batch…"
            # Success is `enclosed`; the caging pull test would double the wait for 100 rollouts.
            results = self.state.execute(o, s, check_cage=False)
            grasped = np.array([r.enclosed for r in results])
            k = int(grasped.sum())
            self.sample_plot.series = band_series(grasped)
            self.sample_plot.title = f"{SAMPLE_N} sampled tendon force sequences: {k} of {SAMPLE_N} grasp"
            self.sample_legend.content = sample_legend(k)
            t = s.durations
            self.sample_md.content = (f"**{k}/{SAMPLE_N} grasp** at ({o[0]:.3f}, {o[1]:.3f}) m; durations "
                                      f"{t.min():.2f}–{t.max():.2f} s")
            self._notify(event, "Sampled", f"{k} of {SAMPLE_N} sampled sequences grasp", color="green")
        finally:
            self._sampling.release()

    # -- per frame -------------------------------------------------------------------------------------
    def _frame(self, frame: Frame) -> None:
        self.scene_view.update(frame)
        now = time.perf_counter()
        if now - self._last_status >= 1.0 / STATUS_HZ:
            self._last_status = now
            rec = f" · **REC {frame.record_s:.1f} s**" if frame.recording else ""
            self.status.content = (
                f"t = {frame.time_s:6.2f} s · {frame.rtf:.2f}× real time · {frame.mode} · "
                f"F = ({frame.forces[0]:.2f}, {frame.forces[1]:.2f}) N · {frame.contact_links} links in contact · "
                f"enclosed: **{'yes' if frame.enclosed else 'no'}**{rec}"
            )
