"""A ``preset-check`` record as a table: the preset's run beside the policy in use, on the same targets.

``spiroflow preset-check`` prints it, and the docs' generated tables (``experiments.doc_tables``,
kind ``preset_check``) render it from the record.
"""

from __future__ import annotations

from typing import Any

from policy.check import difference


def markdown(r: dict[str, Any]) -> str:
    """The preset's check beside the policy in use's, per region."""
    ref = r["reference"]["check"]
    rows = ["| policy | region | one sample | best of {k} |".format(k=r["check"]["set"]["best_of"]), "| --- | --- | --- | --- |"]
    st = r["settings"]
    mixed = f" + {st['replayed']}" if st.get("replayed") else ""
    for name, c in ((f"{st['preset']} preset ({r['demos_trained']} working demos{mixed}: {st['n_train_demos']} trained on)",
                     r["check"]),
                    (f"in use ({r['reference']['id']})", ref)):
        for key in ("band", "r_val"):
            if key in c:
                rows.append(f"| {name} | {key} | {_pct(c[key]['one_sample'])} | {_pct(c[key]['best_of'])} |")
        rows.append(f"| {name} | all | {_pct(c['one_sample'])} | {_pct(c['best_of'])} |")
    verdict = ("no worse than the policy in use" if r["no_worse"] else f"worse: {r['warning']}") + \
        f". Target by target: {difference(r['check'], ref)}"
    took = f"training took {r['train_s']:.0f} s, " if r.get("train_s") else ""
    before = (f"Estimated {r['estimated_train_s']:.0f} s of training before the run" if r.get("estimated_train_s")
              is not None else f"No training: {r.get('demos_measured')} new demos measured ({r.get('rollouts')} rollouts)")
    return "\n".join(rows) + f"\n\n{before}; {took}the whole job {r['job_s']:.0f} s with its check. Verdict: {verdict}."


def _pct(rate: dict[str, Any]) -> str:
    lo, hi = rate["ci95"]
    return f"{100 * rate['success_rate']:.1f} % ({100 * lo:.1f}–{100 * hi:.1f})"
