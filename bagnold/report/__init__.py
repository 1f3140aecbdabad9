"""Report: a study directory rendered as Markdown and a self-contained HTML page.

Takes ``OUT/<study>/`` (``table.csv``, ``study.json`` and each run's ``profiles.csv``,
``bulk.json``, ``summary.json``); gives ``report.md`` and ``report.html`` with figures in the
paper's style (profiles against height, Fig 1; stress against depth with Eq 10), tables and
verdicts. Reads files only: it imports neither engines nor studies.
"""

from bagnold.report.render import render_report

__all__ = ["render_report"]
