"""The report's stylesheet and its 'how to read' text (static, no external fonts or scripts)."""

from __future__ import annotations

from icpnp.config import QualityConfig

CSS = """
:root{--ink:#1f2328;--muted:#5b6570;--line:#d8dee4;--bg:#f3f5f7;--card:#fff}
*{box-sizing:border-box}
body{margin:0;background:var(--bg);color:var(--ink);
font:14px/1.5 "Segoe UI",Roboto,"Helvetica Neue","Liberation Sans","DejaVu Sans",Arial,sans-serif}
header{background:#111827;color:#e5e7eb;padding:14px 32px;display:flex;align-items:baseline;
gap:24px;flex-wrap:wrap}
.brand{font-size:20px;font-weight:700;letter-spacing:.3px}
.brand span{font-weight:400;color:#9ca3af}
.meta{color:#9ca3af;font-size:13px;overflow-wrap:anywhere}
main{max-width:1240px;margin:0 auto;padding:20px 28px 32px}
h2{font-size:16px;margin:0 0 10px;font-weight:650}
h3{font-size:14px;margin:14px 0 6px;font-weight:650}
h3.frame{margin:18px 0 6px;color:var(--muted)}
.sub{font-weight:400;color:var(--muted);font-size:12.5px;margin-left:6px}
.verdict{display:flex;gap:22px;align-items:flex-start;border-radius:10px;padding:18px 22px;
border:1px solid;margin-bottom:16px}
.verdict .badge{flex:0 0 auto;font-size:42px;font-weight:800;letter-spacing:3px;line-height:1;
padding:14px 22px;border-radius:8px;color:#fff;min-width:150px;text-align:center}
.PASS{background:#f0fdf4;border-color:#86efac}.PASS .badge{background:#15803d}
.WARN{background:#fffbeb;border-color:#fcd34d}.WARN .badge{background:#b45309}
.FAIL{background:#fef2f2;border-color:#fca5a5}.FAIL .badge{background:#b91c1c}
.vhead{font-size:19px;font-weight:650;margin-top:2px}
.facts{color:var(--muted);margin:2px 0 6px}
.reasons{margin:6px 0 0;padding-left:20px}
.reasons li{margin:3px 0}
.reasons li.fail::marker{color:#b91c1c}.reasons li.warn::marker{color:#b45309}
.reasons li.fail{font-weight:600}
.grid{display:grid;grid-template-columns:repeat(auto-fit,minmax(420px,1fr));gap:16px;
margin-bottom:16px}
.card{background:var(--card);border:1px solid var(--line);border-radius:10px;
padding:16px 20px;margin-bottom:16px}
.grid .card{margin-bottom:0}
table{border-collapse:collapse}
td,th{padding:4px 10px;text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
th{font-weight:600;color:var(--muted)}
.kv th{text-align:left;padding-left:0}.kv td{text-align:left;white-space:normal}
.mono,.mat{font-family:"DejaVu Sans Mono","Liberation Mono",Menlo,Consolas,monospace;
font-size:13px}
.mat{background:#f6f8fa;border-radius:6px;margin:2px 0 10px}
.mat td{padding:3px 12px}
.unc td.weak{background:#fef3c7;color:#92400e;font-weight:600}
.unc td,.unc th{border-bottom:1px solid #eef1f4}.unc th[scope=row]{text-align:left;padding-left:0}
.corr td{font-family:"DejaVu Sans Mono","Liberation Mono",Menlo,Consolas,monospace;
font-size:12px;padding:3px 8px;border:1px solid #fff;min-width:52px;text-align:center}
.corr th{font-size:12px;text-align:center}
.obs{width:100%}
.obs td,.obs th{border-bottom:1px solid #eef1f4}
.obs tr:first-child th{border-bottom:2px solid var(--line)}
.obs td:nth-child(-n+2),.obs th:nth-child(-n+2){text-align:left}
.obs td.bad{color:#b91c1c;font-weight:700}
.scroll{overflow-x:auto}
.note{color:var(--muted);font-size:12.5px;margin:8px 0 0}
.pair{display:grid;grid-template-columns:1fr 1fr;gap:12px}
figure{margin:0}
figure img{width:100%;height:auto;display:block;border-radius:6px;background:#1e2024}
figcaption{color:var(--muted);font-size:12.5px;padding-top:4px}
figcaption b{color:var(--ink)}
svg.chart{display:block;max-width:880px;font-size:12px;
font-family:"Segoe UI",Roboto,"Liberation Sans","DejaVu Sans",Arial,sans-serif}
svg.chart text{fill:#374151}svg.chart .ct{font-weight:600;font-size:13px}
svg.chart .grid{stroke:#e5e7eb}svg.chart .ax{stroke:#6b7280}
svg.chart .frame{fill:none;stroke:#9ca3af}svg.chart .sep{stroke:#9ca3af;stroke-dasharray:4 4}
svg.chart .line{fill:none;stroke-width:2}
.guide p,.guide li{max-width:980px}
.guide ul{padding-left:20px}
footer{color:var(--muted);font-size:12px;text-align:center;padding:0 0 24px}
"""


def _fail_sigma(q: QualityConfig) -> str:
    rot = getattr(q, "fail_sigma_rotation_deg", None)
    trans = getattr(q, "fail_sigma_translation_m", None)
    if rot is None or trans is None:
        return ""
    return f", or a standard deviation above {rot:g} deg or {100 * trans:g} cm"


def reading_guide(q: QualityConfig) -> str:
    """The 'how to read this report' section (HTML), with the check limits of this run."""
    return f"""
<p><b>The verdict.</b> <b style="color:#15803d">PASS</b>: the solve converged, the lidar
silhouettes fit the masks within their expected error and every direction of the extrinsic is
determined within the warning limits: use it. <b style="color:#b45309">WARN</b>: it passed the
checks, but something limits how far to trust it (the warnings say what, usually weak geometry:
too few frames, all at one distance or in one part of the image); usable, and better with the
frames the warning asks for. <b style="color:#b91c1c">FAIL</b>: a check failed (no convergence,
footprint-vs-mask IoU below {q.min_iou:g}, edges off the outlines by more than
{q.max_edge_rms_ratio:g}x their expected error, an implausible turn from the initial
guess{_fail_sigma(q)}): do not use it; the reasons say what to change. The exit code of
<code>icpnp calibrate</code> is 0 unless the verdict is FAIL.</p>
<ul>
<li><b>Pictures.</b> After calibration the large dots (the object's lidar points) should fill
the mask outline and stop at its edges in every frame; the small dots are the rest of the scan.
In the whole-scan picture, depth edges (poles, cars, walls) should sit on the image's edges.
Before shows the initial guess the run started from.</li>
<li><b>Per observation.</b> IoU compares the lidar footprint (rings drawn as bands) with the
mask; sparse lidars give 0.7-0.9 even when exact. <i>Edge rms / expected</i> near 1 means the
silhouette edges miss the outline by what the lidar's sampling gap and the mask noise explain;
much larger, the points or the mask are not the same object, or the estimate is off.</li>
<li><b>Uncertainty.</b> One standard deviation of each angle and offset, from the final
problem's geometry. A value above {q.max_sigma_rotation_deg:g} deg or
{100 * q.max_sigma_translation_m:g} cm is shaded and makes the verdict WARN; a correlation near
±1 names two parameters the data cannot tell apart (typically depth and a tilt): add frames with
the object at other distances and in other parts of the image.</li>
<li><b>Convergence.</b> The cost should fall and flatten; a curve still falling at the last
iteration did not converge.</li>
</ul>
"""
