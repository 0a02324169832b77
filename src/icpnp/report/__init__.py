"""Pictures and the HTML report written into every results folder; rerun recording as an extra.

- :func:`write_report`: ``OUTDIR/report.html`` (one self-contained file: inline CSS, pictures as
  data URIs, no network) and ``OUTDIR/pictures/*.png`` (per frame ``<stem>_before.png``,
  ``<stem>_after.png``, ``scan_<stem>.png``, and ``convergence.png``).
- :func:`write_rerun`: ``OUTDIR/recording.rrd`` for the rerun viewer (``pip install
  "icpnp[viz]"``).

This package is the only part of icpnp that draws pictures.
"""

from __future__ import annotations

from icpnp.report.recording import RERUN_FILE, require_rerun, write_rerun
from icpnp.report.writer import PICTURES_DIR, REPORT_FILE, remove_report, write_report

__all__ = [
    "PICTURES_DIR",
    "REPORT_FILE",
    "RERUN_FILE",
    "remove_report",
    "require_rerun",
    "write_report",
    "write_rerun",
]
