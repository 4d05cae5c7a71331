"""The page's Demos tab: the dataset's table (paged) and the demo picker, its replay (scrubbable,
:mod:`app.ui_replay`), delete with confirmation, download and upload, and the job that grows the
data where the policy fails.

A tab of the page (:class:`app.tab.TabHost`): ``AppUI`` builds it into its tab group and routes the extend job's
updates to it; a save in the Teleop tab asks it to select the new demo (``select_next``).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import viser

from app.checks import MAX_EXTEND
from app.ui_replay import ReplayPanel
from data.demo import QUALITIES

if TYPE_CHECKING:
    from app.tab import TabHost

TABLE_ROWS = 12
"""Demos per page of the table."""


class DemosTab:
    """The Demos tab's widgets and callbacks."""

    def __init__(self, ui: TabHost) -> None:
        self.ui, self.state, self.sim = ui, ui.state, ui.sim
        self._shown_demo: str | None = None  # the Demo dropdown's selection, as the panel last set or saw it
        self.select_next: str | None = None  # select this demo at the next refresh (the one just saved)
        self._demo_names: tuple[str, ...] = ()
        self._syncing_demo = False  # True while the panel itself sets the dropdown
        # A refresh runs on the UI thread (posted by a dataset change) and on viser's handler thread
        # (right after a save): one at a time, or the two could each take half of the selection.
        self._refreshing = threading.RLock()
        self.replay = ReplayPanel(ui, lambda: str(self.demo_pick.value))  # the picked demo's scrubbable replay

    def wire(self) -> None:
        """Connect the buttons, the picker and the page number (every action behind the controls guard)."""
        guarded = self.ui.guarded
        self.replay.wire()
        for btn, fn in ((self.delete_btn, self._delete), (self.refine_btn, self._refine),
                        (self.download_btn, self._download), (self.download_lerobot_btn, self._download_lerobot),
                        (self.extend_btn, self._extend), (self.label_btn, self._save_label),
                        (self.extend_cancel_btn, self.ui.cancel_job)):
            btn.on_click(guarded(fn))
        self.upload_btn.on_upload(guarded(self._upload))
        self.demo_pick.on_update(self._demo_picked)
        self.demo_page.on_update(lambda _: self.refresh())

    def build(self, gui: Any) -> None:
        """The Demos tab's widgets."""
        self.demos_md = gui.add_markdown("")
        self.demo_page = gui.add_number("Table page", initial_value=1, min=1, max=1, step=1)
        self.demo_pick = gui.add_dropdown("Demo", ("-",))
        self.replay.build(gui)
        self.delete_btn = gui.add_button("Delete", icon=viser.Icon.TRASH, color="red")
        self.refine_btn = gui.add_button("Refine this demo", icon=viser.Icon.WAND,
                                         hint="rescue a near miss: search small changes to its forces that grasp "
                                              "(~20-40 s); the result is saved as a new demo, the original kept")
        self.refine_md = gui.add_markdown("")
        with gui.add_folder("Label the demo", expand_by_default=False):
            self.quality = gui.add_dropdown("Quality", QUALITIES, initial_value="unlabelled",
                                            hint="bad demos can be left out of training (Train tab)")
            self.tags = gui.add_text("Tags", initial_value="", hint="comma-separated, e.g. slow, missed")
            self.note = gui.add_text("Note", initial_value="")
            self.label_btn = gui.add_button("Save label", icon=viser.Icon.TAG)
        self.download_btn = gui.add_button("Download dataset", icon=viser.Icon.DOWNLOAD, hint="the HDF5 file")
        self.download_lerobot_btn = gui.add_button("Download as LeRobot v3", icon=viser.Icon.DOWNLOAD,
                                                   hint="a zipped LeRobotDataset v3.0 folder (parquet)")
        self.upload_btn = gui.add_upload_button("Upload dataset", icon=viser.Icon.UPLOAD, mime_type=".h5")
        with gui.add_folder("Grow the data where the policy fails"):
            self.extend_n = gui.add_number("Expert demos to add", initial_value=10, min=1, max=MAX_EXTEND, step=1)
            self.extend_btn = gui.add_button("Add demos where it fails", icon=viser.Icon.PLUS,
                                             hint="try the policy in use over the workspace; the expert "
                                                  "demonstrator solves K of the targets it missed (~15 s each)")
            self.extend_cancel_btn = gui.add_button("Cancel adding", disabled=True)
            self.extend_progress = gui.add_progress_bar(0.0, animated=False)
            self.extend_md = gui.add_markdown("")

    def refresh(self) -> None:
        with self._refreshing:
            self._refresh()

    def _refresh(self) -> None:
        rows = self.state.data.demo_summaries()
        names = tuple(r["name"] for r in rows) or ("-",)
        pages = max(1, -(-len(rows) // TABLE_ROWS))
        self.demo_page.max = pages
        page = min(max(1, int(self.demo_page.value)), pages)
        # The selection: the demo just saved, else the one selected before (kept across a delete
        # of another demo), else the neighbour of a deleted one.
        prev, wanted = self._shown_demo, self.select_next
        self.select_next = None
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
                 "| demo | source | target (x, z) m | T s | ok | label |", "|---|---|---|---|---|---|"]
        shown = rows[(page - 1) * TABLE_ROWS : page * TABLE_ROWS]
        lines += [f"| {r['name']} | {r['source']} | {r['target'][0]:.3f}, {r['target'][1]:.3f} | "
                  f"{r['duration_s']:.2f} | {'yes' if r['success'] else 'no'} | {_label_text(r)} |" for r in shown]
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
        self._show_label(rows)
        self.replay.show(pick)  # read again: an upload or a label can change a demo under the same name

    def _show_label(self, rows: list[dict[str, Any]] | None = None) -> None:
        """Fill the label widgets from the selected demo's label."""
        row = next((r for r in rows or self.state.data.demo_summaries() if r["name"] == self._shown_demo), None)
        if row is not None:
            self.quality.value, self.tags.value, self.note.value = row["quality"], ", ".join(row["tags"]), row["note"]

    def _demo_picked(self, _: Any) -> None:
        if not self._syncing_demo:
            self._shown_demo = self.demo_pick.value
            self._show_label()
            self.replay.show(self._shown_demo)

    def _save_label(self, event: Any) -> None:
        name = self.demo_pick.value
        tags = [t.strip() for t in str(self.tags.value).split(",") if t.strip()]
        self.select_next = name  # the table turns to the labelled demo's page
        d = self.state.data.label_demo(name, str(self.quality.value), tags, str(self.note.value))
        self.ui.notify(event, "Label saved", f"{d.name}: {_label_text({'quality': d.quality, 'tags': d.tags})}",
                       color="green", seconds=3.0)

    def _delete(self, event: Any) -> None:
        name = self.demo_pick.value
        self.state.data.demo(name)  # refuse unknown names before asking
        with event.client.gui.add_modal(f"Delete {name}?") as modal:
            event.client.gui.add_markdown(f"This removes **{name}** from `{self.state.dataset_path.name}`.")
            yes = event.client.gui.add_button("Delete", color="red")
            no = event.client.gui.add_button("Cancel")

            @yes.on_click
            def _(_: Any) -> None:
                modal.close()
                count = self.state.data.delete_demo(name)
                self.ui.notify(event, "Demo deleted", f"{name} deleted; {count} demos left.")

            @no.on_click
            def _(_: Any) -> None:
                modal.close()

    def _download(self, event: Any) -> None:
        event.client.send_file_download(self.state.dataset_path.name, self.state.data.dataset_bytes(), save_immediately=True)

    def _download_lerobot(self, event: Any) -> None:
        body = self.state.data.dataset_lerobot_zip()
        event.client.send_file_download(self.state.dataset_path.stem + "_lerobot.zip", body, save_immediately=True)

    def _upload(self, event: Any) -> None:
        f = event.target.value
        count = self.state.data.upload(f.content, f.name)
        self.ui.notify(event, "Dataset loaded", f"{f.name}: {count} demos; it is now the current dataset.", color="green")

    def _extend(self, event: Any) -> None:
        job = self.state.start_extend(int(self.extend_n.value))
        self.extend_btn.disabled = True
        self.extend_cancel_btn.disabled = False
        self.extend_md.content = f"{job.id}: trying the policy over the workspace, then the expert adds {job.total} demos…"

    def _refine(self, event: Any) -> None:
        name = self.demo_pick.value
        self.state.data.demo(name)  # an unknown name is refused here
        job = self.state.jobs.start_refine(self.state.dataset_path, name)
        self.refine_btn.disabled = True
        self.refine_md.content = f"{job.id}: refining **{name}** near its own forces…"

    def on_refine_job(self, status: Any, final: bool) -> None:
        name = status.settings["demo"]
        self.refine_md.content = f"{status.id} **{status.state}**: {status.step} of {status.total} rollouts"
        if not final:
            return
        self.refine_btn.disabled = False
        if status.state == "failed":
            self.ui.notify(None, "Refine failed", status.error or "", color="red")
        elif status.settings.get("rescued"):
            new = self.state.data.demo_summaries()[-1]["name"]
            self.select_next = new
            self.refresh()
            self.refine_md.content = (f"{name} refined into **{new}** ({status.settings['rms_change_n']:.2f} N "
                                      f"RMS from the original, played ×{status.settings['time_scale']:.2f}); {name} is kept.")
            self.ui.notify(None, "Refined", self.refine_md.content, color="green")
        elif status.state == "done":
            self.refine_md.content = f"No grasp found near {name}'s forces in {status.step} rollouts; nothing was saved."
            self.ui.notify(None, "Refine found no grasp", self.refine_md.content, color="yellow")

    def on_extend_job(self, status: Any, final: bool) -> None:
        self.extend_progress.value = 100.0 * status.progress
        eta = f", ETA {status.eta_s:.0f} s" if status.eta_s else ""
        self.extend_md.content = f"{status.id} **{status.state}**: {status.step} of {status.total} demos added{eta}"
        if final:
            self.extend_btn.disabled = False
            self.extend_cancel_btn.disabled = True
            if status.state == "failed":
                self.ui.notify(None, "Adding demos failed", status.error or "", color="red")
            else:
                self.ui.notify(None, f"Adding demos {status.state}", f"{status.step} expert demos added to the dataset",
                             color="green")


def _label_text(row: Mapping[str, Any]) -> str:
    """A demo's label for the table: its quality, then its tags."""
    return " ".join([str(row["quality"]), *(f"#{t}" for t in row["tags"])]) if row["quality"] != "unlabelled" or row["tags"] else ""
