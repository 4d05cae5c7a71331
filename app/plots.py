"""What the page's plots and lists show, as pure functions of the data: the Sample 100 force band
(uPlot series, fills, columns, legend), the training plot's columns, a policy's dropdown label."""

from __future__ import annotations

from typing import Any

import numpy as np
from viser import uplot

SAMPLE_N = 100
SAMPLE_RGBA = ("rgba(200,40,40,0.25)", "rgba(40,90,200,0.25)")
MISSED_RGBA = "rgba(120,120,120,0.18)"
BAND_FILL = ("rgba(150,0,0,0.10)", "rgba(0,40,150,0.10)")
MEAN_RGB = ("rgb(150,0,0)", "rgb(0,40,150)")


def band_series(grasped: np.ndarray | None = None) -> tuple[uplot.Series, ...]:
    """x, then every sample (L, R interleaved; coloured when it grasped, grey when it did not,
    coloured while not yet run), then each tendon's mean, p10 and p90."""
    x = uplot.Series(label="t / T")
    samples = [uplot.Series(label=f"{'L' if i % 2 == 0 else 'R'} {i // 2}", width=1,
                            stroke=SAMPLE_RGBA[i % 2] if grasped is None or grasped[i // 2] else MISSED_RGBA)
               for i in range(2 * SAMPLE_N)]
    summary = []
    for k, side in enumerate(("left", "right")):
        summary += [
            uplot.Series(label=f"{side} mean", stroke=MEAN_RGB[k], width=3),
            uplot.Series(label=f"{side} p10", stroke=MEAN_RGB[k], width=1.5, dash=(4, 4)),
            uplot.Series(label=f"{side} p90", stroke=MEAN_RGB[k], width=1.5, dash=(4, 4)),
        ]
    return (x, *samples, *summary)


def band_fills() -> tuple[uplot.Band, ...]:
    """The p10–p90 band of each tendon filled, so it reads as a band among 200 thin lines."""
    first = 1 + 2 * SAMPLE_N
    return tuple(uplot.Band(series=(first + 3 * k + 2, first + 3 * k + 1), fill=BAND_FILL[k]) for k in range(2))


def sample_legend(k: int | None) -> str:
    """The Sample 100 plot's legend, in words."""
    runs = ("coloured thin lines: the sampled sequences (not run yet)" if k is None else
            f"coloured thin lines: the **{k} of {SAMPLE_N}** sequences that grasped in simulation; grey: the "
            f"{SAMPLE_N - k} that did not")
    return (f"**Legend** — red: left tendon, blue: right; thick line: mean; shaded band between dashed lines: "
            f"10th–90th percentile; {runs}.")


def band_data(forces: np.ndarray) -> tuple[np.ndarray, ...]:
    """uPlot columns for sampled forces (M, N, 2) [N]: x = t/T, then every sample (L, R interleaved),
    then mean, p10 and p90 of each tendon."""
    m, n, _ = forces.shape
    x = np.linspace(0.0, 1.0, n)
    cols = [x] + [forces[i, :, k] for i in range(m) for k in range(2)]
    for k in range(2):
        f = forces[:, :, k]
        cols += [f.mean(0), np.percentile(f, 10, axis=0), np.percentile(f, 90, axis=0)]
    return tuple(np.asarray(c, dtype=np.float64) for c in cols)


def _pct(r: dict[str, Any]) -> str:
    return f"{100 * r['success_rate']:.0f} %"


def policy_label(e: dict[str, Any]) -> str:
    """The dropdown's text for a policy entry: its name and the number that says how good it is."""
    m = e.get("measured") or {}
    c = e.get("check")
    if c is not None:
        score = f"one sample {_pct(c['one_sample'])}, best of {c['set']['best_of']} {_pct(c['best_of'])} checked"
        if e.get("warning"):
            score += ", worse than the policy in use then"
    elif "r_val_verify" in m:
        score = f"{100 * m['r_val_verify']['success_rate']:.0f} % of R_val verified"
    elif e.get("val") is not None:
        score = f"val {e['val']:.4f}"
    else:
        score = "not measured"
    return f"{e['label']} ({score})"


def check_line(check: dict[str, Any], reference: dict[str, Any] | None) -> str:
    """A finished run's check in one line, beside the policy in use's on the same targets."""
    n, k = check["one_sample"]["n"], check["set"]["best_of"]
    line = f"Checked on {n} fixed targets: one sample **{_pct(check['one_sample'])}**, best of {k} **{_pct(check['best_of'])}**"
    if reference is not None:
        from policy.check import difference

        ref = reference["check"]
        line += (f"; the policy in use ({reference['id']}): {_pct(ref['one_sample'])} and {_pct(ref['best_of'])}. "
                 f"Target by target: {difference(check, ref)}")
    return line + "."


def check_table(policies: list[dict[str, Any]], in_use: str | None) -> str:
    """The listed policies' checks on the same fixed targets, as a Markdown table ("" when none has one)."""
    rows = [e for e in policies if e.get("check") is not None]
    if not rows:
        return ""
    c0 = rows[0]["check"]
    lines = ["", "", f"Checked on the same {c0['one_sample']['n']} fixed targets "
             f"({c0['set']['n_band']} band, {c0['set']['n_rval']} R_val):", "",
             f"| policy | one sample | best of {c0['set']['best_of']} | val MSE |", "| --- | --- | --- | --- |"]
    for e in rows:
        c = e["check"]
        name = e["id"] + (" (in use)" if e["id"] == in_use else "") + (" ⚠ worse" if e.get("warning") else "")
        val = f"{e['val']:.4f}" if e.get("val") is not None else "–"
        lines.append(f"| {name} | {_pct(c['one_sample'])} | {_pct(c['best_of'])} | {val} |")
    return "\n".join(lines)


def loss_data(history: np.ndarray, val: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """uPlot columns of the training plot: steps, the loss at them, and the validation MSE joined
    between its measurements (every ``val_every`` steps) onto the same steps; floored at 1e-6 for
    the log scale. Before the first validation the first measurement is shown."""
    steps, loss = history[:, 0], np.maximum(history[:, 1], 1e-6)
    v = np.interp(steps, val[:, 0], val[:, 1]) if len(val) else loss
    return steps, loss, np.maximum(v, 1e-6)


def links_phrase(n: int) -> str:
    """'1 link', '3 links': the count of links in contact as the page says it."""
    return f"{n} link" if n == 1 else f"{n} links"


FORCE_RGB = ("rgb(200,40,40)", "rgb(40,90,200)")
CURSOR_RGB = ("rgb(120,0,0)", "rgb(0,30,120)")


def replay_series() -> tuple[uplot.Series, ...]:
    """The replay plot: time, the two recorded forces, and a cursor point on each at the shown sample."""
    cursors = tuple(uplot.Series(label=f"{side} now", stroke=CURSOR_RGB[k], width=0,
                                 points={"show": True, "size": 9, "fill": CURSOR_RGB[k]})
                    for k, side in enumerate(("left", "right")))
    lines = tuple(uplot.Series(label=f"{side} [N]", stroke=FORCE_RGB[k], width=2)
                  for k, side in enumerate(("left", "right")))
    return (uplot.Series(label="t [s]"), *lines, *cursors)


def replay_data(t: np.ndarray, forces: np.ndarray, k: int) -> tuple[np.ndarray, ...]:
    """uPlot columns for a demo's stamps ``t`` (n,) [s] and forces (n, 2) [N] with the cursor at
    sample ``k``: t, left, right, then each tendon's force at k alone (NaN elsewhere, drawn as a point)."""
    cursor = np.full((2, len(t)), np.nan)
    cursor[:, k] = forces[k]
    return tuple(np.asarray(c, dtype=np.float64) for c in (t, forces[:, 0], forces[:, 1], cursor[0], cursor[1]))


def demo_stats(d: Any) -> str:
    """A demo's stats beside its replay: duration, samples, peak forces, its verdict and contacts
    (as judged when it was recorded)."""
    g = d.grasp or {}
    verdict = ("encloses the object" if d.success else "does not enclose the object") + \
        (", caged" if g.get("caged") else "")
    contact = f"{links_phrase(int(g['links_in_contact']))} in contact at the end" if "links_in_contact" in g \
        else "contacts not recorded"
    peak = d.forces.max(axis=0)
    return (f"**{d.name}** ({d.source}): {d.duration_s:.2f} s, {len(d.t)} samples · peak forces "
            f"L {peak[0]:.2f} N, R {peak[1]:.2f} N · {verdict}; {contact}")
