"""Experiments: the studies, the paper's reproduction, the report, the expert's coverage, the basin of its
plans and the design sweep, growing the data where a policy fails, the shipped policy, and the export
for hardware.

They orchestrate the layers below (``policy``, ``data``, ``sim``) and write result files
(JSON, Markdown, figures); nothing below imports them. ``app`` (the CLI and the web app) calls them.
"""
