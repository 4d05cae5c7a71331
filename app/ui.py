"""The viser control panel: teleoperation, recording, target placement, demos, policy and download.

The GUI is shared by every connected browser (all see the same sliders, plots and status); one
browser at a time holds the controls (``AppState.controls``). A change from a watcher is undone
and answered with a notification, so a second browser cannot move the arm. Callbacks run on
viser's thread pool; they only call ``AppState``/``LiveSim`` methods, which take the locks.

Every other thread reaches the panel through the UI thread (``LiveSim.events``): the physics
thread's frames and sequence ends, and the jobs' and HTTP handlers' ``on_job``/``on_dataset``/
``on_policy`` are posted there, so viser is only ever called from its own handler threads and that one.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import viser

from app.checks import RequestError
from app.jobs import ACTIVE
from app.live import Frame
from app.plots import links_phrase
from app.scene import SceneView, table_point
from app.state import AppState
from app.ui_demos import DemosTab
from app.ui_guide import GuidePanel
from app.ui_policy import PolicyTabs
from sim.config import SHAPES
from sim.errors import SpiroflowError
from sim.limits import LIVE_SPEED_RANGE

STATUS_HZ = 5.0


HOWTO = """1. **Teleop**: move the two tendon sliders, or hold keys: **W / S** the left tendon up / down,
   **↑ / ↓** the right one (1 N/s; with **Shift** 0.25 N/s; a tap is 0.05 N), **Space** releases both;
   a gamepad's left and right triggers set the two tendons (0–4 N).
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

    def __init__(self, server: viser.ViserServer, state: AppState, lighting: str = "full") -> None:
        self.server = server
        self.state = state
        self.sim = state.sim
        self.gui = server.gui
        self.scene_view = SceneView(server, self.sim.env, state.cfg.workspace, lighting)
        self._last_status = 0.0
        self._names: dict[int, str] = {}
        self._n_browsers = 0  # browsers that have connected so far
        self.learn = PolicyTabs(self)  # the Train and Grasp tabs
        self.demos = DemosTab(self)
        self.guide = GuidePanel(self)  # the Teleop tab's ghost to follow and contact line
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
            self.demos.build(gui)
        with tabs.add_tab("Train", viser.Icon.BRAIN):
            self.learn.build_train(gui)
        with tabs.add_tab("Grasp", viser.Icon.HAND_GRAB):
            self.learn.build_grasp(gui)
        self._wire()
        self.demos.refresh()
        self.learn.refresh_policy()

    def _build_teleop(self, gui: Any) -> None:
        """The Teleop tab's widgets."""
        fmax = self.state.cfg.f_max_n
        self.f_left = gui.add_slider("Left tendon [N]", min=0.0, max=fmax, step=SLIDER_STEP_N, initial_value=0.0,
                                     hint="tension of tL, on the -x side: curls the arm toward -x")
        self.f_right = gui.add_slider("Right tendon [N]", min=0.0, max=fmax, step=SLIDER_STEP_N, initial_value=0.0,
                                      hint="tension of tR, on the +x side: curls the arm toward +x")
        lo, hi = LIVE_SPEED_RANGE
        self.speed = gui.add_slider("Speed [× real time]", min=lo, max=hi, step=0.05, initial_value=self.sim.speed,
                                    hint="slow motion while you teleoperate and record; a demo keeps simulated time")
        self.reset_btn = gui.add_button("Reset", icon=viser.Icon.REFRESH, hint="arm back to rest, forces to 0")
        self.record_btn = gui.add_button("Record", icon=viser.Icon.PLAYER_RECORD, color="red",
                                         hint="reset the arm to rest and record the forces from now")
        self.stop_btn = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP, disabled=True)
        self.save_btn = gui.add_button("Save", icon=viser.Icon.DEVICE_FLOPPY, disabled=True, color="green")
        self.discard_btn = gui.add_button("Discard", icon=viser.Icon.TRASH, disabled=True)
        self.record_md = gui.add_markdown("")
        with gui.add_folder("Guidance"):
            self.guide.build(gui)
        with gui.add_folder("Target and object"):
            x, z = self.sim.target
            self.target_x = gui.add_number("Target x [m]", initial_value=round(x, 4), step=0.001)
            self.target_z = gui.add_number("Target z [m]", initial_value=round(z, 4), step=0.001)
            self.place_btn = gui.add_button("Place target", hint="or click on the table")
            self.shape = gui.add_dropdown("Object shape", SHAPES, initial_value=self.sim.obj.shape)
            self.size_mm = gui.add_number("Object size [mm]", initial_value=self.sim.obj.size_m * 1000,
                                          min=10.0, max=80.0, step=1.0)

    def _wire(self) -> None:
        self.f_left.on_update(self._force_changed)
        self.f_right.on_update(self._force_changed)
        self.take_btn.on_click(self._take)
        self.release_btn.on_click(self._release)
        for btn, fn in ((self.reset_btn, self._reset), (self.record_btn, self._record), (self.stop_btn, self._stop),
                        (self.save_btn, self._save), (self.discard_btn, self._discard),
                        (self.place_btn, self._place)):
            btn.on_click(self.guarded(fn))
        self.shape.on_update(self.guarded(self._object))
        self.speed.on_update(self._speed_changed)
        self.size_mm.on_update(self.guarded(self._object))
        self.demos.wire()
        self.learn.wire()

    # -- clients and the controls ---------------------------------------------------------------------
    def _connect(self, client: viser.ClientHandle) -> None:
        self._n_browsers += 1  # people count from 1
        self._names[client.client_id] = f"browser #{self._n_browsers}"
        self.scene_view.connect(client)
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

    def guarded(self, fn: Any) -> Any:
        def run(event: Any) -> None:
            if not self._allowed(event):
                return
            try:
                fn(event)
            except SpiroflowError as e:
                self.notify(event, "Refused", e.detail, color="red")
        return run

    def notify(self, event: Any, title: str, body: str, color: Any = None, seconds: float = 6.0) -> None:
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
            self.notify(event, "Force limited", f"tendon forces are 0–{fmax:g} N; typed ({typed[0]:g}, {typed[1]:g}) N, "
                         f"applied ({f[0]:g}, {f[1]:g}) N", color="yellow", seconds=4.0)
        self.sim.set_forces(f)

    def _speed_changed(self, event: Any) -> None:
        if not self._allowed(event):
            self.speed.value = self.sim.speed  # undo the watcher's change
            return
        self.sim.set_speed(float(self.speed.value))

    def _set_sliders(self, forces: np.ndarray) -> None:
        self.f_left.value, self.f_right.value = float(forces[0]), float(forces[1])

    def show_target(self, target: tuple[float, float]) -> None:
        """The Teleop panel's target boxes show ``target`` [m] (rounded to 0.1 mm)."""
        self.target_x.value, self.target_z.value = round(float(target[0]), 4), round(float(target[1]), 4)

    def cancel_job(self, event: Any) -> None:
        """Cancel the running background job (training, adding demos, refining), if any."""
        job = self.state.jobs.running()
        if job is not None:
            self.state.jobs.cancel(job.id)

    def hold_sequence_end(self) -> None:
        """After a Grasp or a Replay the arm stays under the sequence's last forces (so the grasp
        stays visible), rounded to the sliders' step, and the sliders show exactly those forces."""
        f = np.clip(np.round(self.sim.forces / SLIDER_STEP_N) * SLIDER_STEP_N, 0.0, self.state.cfg.f_max_n)
        f = np.round(f, 2)  # 0.05-multiples without float noise, as the slider shows them
        self.sim.set_forces(f)
        self._set_sliders(f)

    def _reset(self, event: Any) -> None:
        if self.sim.recording:
            raise RequestError("a recording is running: press Stop first (Reset would end it without a demo)", 409)
        self.sim.reset()
        self._set_sliders(np.zeros(2))
        self._recording_buttons()

    def _record(self, event: Any) -> None:
        self.state.data.set_pending(None)
        self.sim.start_recording()  # from rest at 0 N, whatever the arm was doing
        self._set_sliders(np.zeros(2))
        self._recording_buttons()
        self.notify(event, "Recording", "the arm is back at rest; drive the sliders, then press Stop", seconds=3.0)

    def _stop(self, event: Any) -> None:
        out = self.sim.stop_recording()
        if out is None:
            self.notify(event, "Too short", "a demo needs at least two samples (40 ms)", color="yellow")
        else:
            self.state.data.set_pending(out)
            demo, res = out
            verdict = "encloses the object" if res.enclosed else "does not enclose the object"
            self.record_md.content = (f"Recorded **{demo.duration_s:.2f} s** at target ({demo.target[0]:.3f}, "
                                      f"{demo.target[1]:.3f}) m: {verdict} ({links_phrase(res.links_in_contact)}). "
                                      "Save or Discard.")
        self._recording_buttons()

    def _save(self, event: Any) -> None:
        pending = self.state.data.pending
        encloses = pending is None or pending[1].enclosed
        name, count = self.state.data.save_pending()
        self.demos.select_next = name
        self.demos.refresh()
        note = "" if encloses else " It does not enclose the object: delete it if it should not teach the policy."
        self.record_md.content = f"Saved **{name}**; the dataset has **{count}** demos.{note}"
        self.notify(event, "Demo saved", f"{name} saved; the dataset now has {count} demos.{note}",
                     color="green" if encloses else "yellow", seconds=6.0 if encloses else 10.0)
        self._recording_buttons()

    def _discard(self, event: Any) -> None:
        self.state.data.set_pending(None)
        self.record_md.content = ""  # a notification to this browser, not a line every later browser sees
        self.notify(event, "Recording discarded", "nothing was saved", seconds=3.0)
        self._recording_buttons()

    def _recording_buttons(self) -> None:
        rec, pending = self.sim.recording, self.state.data.pending is not None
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
            self.notify(event, "Target refused", f"{shown} outside the workspace: {self.state.cfg.workspace.in_words()}. "
                         f"The object stays at ({x:.3f}, {z:.3f}) m.", color="red", seconds=8.0)
            return
        self.sim.reset(target=o)
        self._set_sliders(np.zeros(2))
        self.target_x.value, self.target_z.value = round(o[0], 4), round(o[1], 4)
        self.notify(event, "Target placed", f"object at ({o[0]:.3f}, {o[1]:.3f}) m", seconds=2.5)

    def _object(self, event: Any) -> None:
        if event.client is None:
            return
        if self.sim.recording:
            o = self.sim.obj  # the boxes go back to the object being recorded
            self.shape.value, self.size_mm.value = o.shape, o.size_m * 1000
            raise RequestError("stop the recording before changing the object", 409)
        obj = self.state.object_spec(self.shape.value, self.size_mm.value / 1000.0)
        self.sim.reset(obj=obj)

    # -- what other threads tell the panel (run on the UI thread) ---------------------------------------
    def on_dataset(self) -> None:
        """The dataset changed (from any thread): the Demos tab is refreshed on the UI thread."""
        self.sim.events.post(self.demos.refresh)

    def on_policy(self) -> None:
        """The policy list or the policy in use changed (from any thread)."""
        self.sim.events.post(self.learn.refresh_policy)

    def on_job(self, status: Any) -> None:
        """A job's progress (from its thread), shown on the UI thread."""
        self.sim.events.post(self._show_job, status)

    def _show_job(self, status: Any) -> None:
        """The extend and refine jobs in the Demos tab, training in the Train tab."""
        if status.kind == "extend":
            self.demos.on_extend_job(status, status.state not in ACTIVE)
        elif status.kind == "refine":
            self.demos.on_refine_job(status, status.state not in ACTIVE)
        else:
            self.learn.on_train_job(status)

    # -- per frame -------------------------------------------------------------------------------------
    def _frame(self, frame: Frame) -> None:
        self.scene_view.update(frame)
        self.guide.on_frame(frame)
        now = time.perf_counter()
        if now - self._last_status >= 1.0 / STATUS_HZ:
            self._last_status = now
            rec = f" · **REC {frame.record_s:.1f} s**" if frame.recording else ""
            slow = f" (slow motion {self.sim.speed:g}×)" if self.sim.speed < 1 else ""
            self.status.content = (
                f"t = {frame.time_s:6.2f} s · {frame.rtf:.2f}× real time{slow} · {frame.mode} · "
                f"F = ({frame.forces[0]:.2f}, {frame.forces[1]:.2f}) N · {links_phrase(frame.contact_links)} in contact · "
                f"enclosed: **{'yes' if frame.enclosed else 'no'}**{rec}"
            )
