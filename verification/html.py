"""The report as one self-contained HTML page: summary, pictures of the mesh (when given), gate
table, histograms (matplotlib, Agg, embedded as base64 PNG), the worst items with their location,
stage timings.

A small inline script marks `<body data-plots="ok N">` once all N plots have decoded (or
"broken K" when K did not), so a headless browser can check that the page shows its plots.
"""

from __future__ import annotations

import base64
import html
import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import FuncFormatter, NullFormatter  # noqa: E402

from verification.gates import GATES, matches  # noqa: E402

CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 3px 8px; text-align: left; }
.pass { background: #d8f5d8; } .fail { background: #f9d0d0; font-weight: bold; } .off { color: #888; }
.plots { display: flex; flex-wrap: wrap; gap: 8px; } .plots figure { margin: 0; }
figcaption { font-size: 0.8em; max-width: 380px; }
"""

SCRIPT = """
window.addEventListener('load', function () {
  var imgs = document.querySelectorAll('img.plot'), broken = 0;
  imgs.forEach(function (i) { if (!i.complete || i.naturalWidth === 0) broken++; });
  document.body.dataset.plots = broken ? 'broken ' + broken : 'ok ' + imgs.length;
});
"""


def png_uri(fig) -> str:
    """Return the figure as a data: URI of a PNG, and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def histogram_png(name: str, summary: dict, limits: list[float]) -> str | None:
    """Return the histogram of one metric summary (with its gate limits as red lines) as a data URI."""
    hist = summary.get("histogram") or {}
    if not hist.get("counts"):
        return None
    edges, counts = hist["edges"], hist["counts"]
    fig, ax = plt.subplots(figsize=(4.6, 2.6))
    fig.subplots_adjust(left=0.14, right=0.97, bottom=0.2, top=0.9)
    ax.bar(edges[:-1], counts, width=[b - a for a, b in zip(edges[:-1], edges[1:])], align="edge",
           color="#1f77b4", edgecolor="white", linewidth=0.3)
    for limit in limits:
        ax.axvline(limit, color="#d62728", linewidth=1.5)
    ax.set_title(name, fontsize=9, parse_math=False)
    ax.set_xlabel(summary["label"], fontsize=7, parse_math=False)
    ax.set_ylabel(f"{summary['items']} count", fontsize=7, parse_math=False)
    ax.tick_params(labelsize=7)
    if max(counts) > 50 * max(1, sorted(counts)[len(counts) // 2]):
        ax.set_yscale("symlog", linthresh=1)
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(NullFormatter())
    return png_uri(fig)


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _items_table(items: list[dict]) -> str:
    rows = "".join(f"<tr><td>{_fmt(i['items'])}</td><td>{i['index']}</td><td>{_fmt(i['value'])}</td>"
                   f"<td>({', '.join(f'{c:.4g}' for c in i['location'])})</td></tr>" for i in items)
    return f"<table><tr><th>item</th><th>index</th><th>value</th><th>location</th></tr>{rows}</table>"


def render_html(report: dict, pictures=()) -> str:
    """Return the HTML page of a report made by `build_report`, with `pictures` ((name, caption,
    data URI) each, `verification.pictures.mesh_pictures`) shown after the summary."""
    e = html.escape
    status = "PASSED" if report["passed"] else "FAILED: " + ", ".join(report["failed"])
    out = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>vascfem verification</title>"
           f"<style>{CSS}</style><script>{SCRIPT}</script></head><body>",
           f"<h1>vascfem verification: <span class='{'pass' if report['passed'] else 'fail'}'>{e(status)}</span></h1>"]
    if report.get("source"):
        out.append(f"<p>mesh: {e(str(report['source']))}</p>")
    mesh = report["mesh"]
    facts = {"order": mesh["order"], "points": mesh["points"], **mesh["cells"], **{f"facets {k}": v for k, v in mesh["facets"].items()},
             "volume": mesh["volume"], "reference volume": mesh.get("reference_volume"),
             "volume error": mesh.get("volume_error")}
    out.append("<table>" + "".join(f"<tr><th>{e(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in facts.items()) + "</table>")
    out += [f"<p>{e(n)}</p>" for n in report["notes"]]
    if pictures:
        out.append("<h2>Mesh</h2><div class='plots'>")
        out += [f"<figure><img class='plot mesh' alt='{e(name)}' src='{uri}'><figcaption>{e(caption)}</figcaption></figure>"
                for name, caption, uri in pictures]
        out.append("</div>")
    out.append("<h2>Gates</h2><table><tr><th>gate</th><th>rule</th><th>worst value</th><th>failing</th><th>result</th></tr>")
    for g in report["gates"]:
        cls, word = {True: ("pass", "pass"), False: ("fail", "FAIL"), None: ("off", "off")}[g["passed"]]
        out.append(f"<tr class='{cls}'><td>{e(g['name'])}</td><td>{e(g['threshold'])}: {e(g['rule'])}</td>"
                   f"<td>{_fmt(g['value'])}</td><td>{g['failures']}</td><td>{word}</td></tr>")
    out.append("</table>")
    for g in report["gates"]:
        if g["passed"] is False:
            out.append(f"<h2>Failing items of gate {e(g['name'])}</h2>" + _items_table(g["items"]))
    active = [g for g in report["gates"] if g["limit"] is not None]
    out.append("<h2>Metrics</h2><div class='plots'>")
    for name, s in report["metrics"].items():
        lim = [g["limit"] for g in active if matches(name, GATES[g["name"]][2])]
        uri = histogram_png(name, s, lim)
        if uri:
            caption = f"{e(s['label'])}: min {_fmt(s.get('min'))}, median {_fmt(s.get('median'))}, max {_fmt(s.get('max'))}"
            out.append(f"<figure><img class='plot' alt='{e(name)}' src='{uri}'><figcaption>{caption}</figcaption></figure>")
    out.append("</div><h2>Worst items per metric</h2>")
    for name, s in report["metrics"].items():
        out.append(f"<details><summary>{e(name)} ({s['count']} {e(s['items'])})</summary>{_items_table(s['worst'])}</details>")
    if report.get("valence"):
        v = report["valence"]
        out.append(f"<h2>Wall valence</h2><p>share of interior vertices at 6: {_fmt(v['share_at_6'])}; "
                   f"min {v['min']}, max {v['max']}; histogram {e(str(v['histogram']))}</p>")
    bl = report["boundary_layer"]
    out.append(f"<h2>Boundary layer</h2><p>coverage {_fmt(bl['coverage'])}; layers per wall facet {e(str(bl['layers']))}"
               f"{'; ' + e(bl['note']) if bl.get('note') else ''}</p>")
    if bl.get("thinning"):
        t = bl["thinning"]
        moved = (f"; the wall was unfolded at {t['wall_vertices_moved']} vertices so the layer could grow"
                 if t.get("wall_vertices_moved") else "")
        out.append(f"<p>full layer on {_fmt(t['full_share'])} of the wall area, thinned to fit on "
                   f"{_fmt(t['thinned_share'])}, ended (under 10% of the requested thickness) on "
                   f"{_fmt(t['none_share'])}; below half on {_fmt(t['below_half_share'])}; least factor "
                   f"{_fmt(t['least_factor'])} at {e(str(t['least_factor_at']))}{e(moved)}</p>")
        if t["regions"]:
            out.append("<table><tr><th>region below half</th><th>wall area share</th><th>least factor</th>"
                       "<th>vertices</th><th>why</th></tr>" +
                       "".join(f"<tr><td>{e(str(r['at']))}</td><td>{_fmt(r['area_share'])}</td><td>"
                               f"{_fmt(r['min_factor'])}</td><td>{r['vertices']}</td><td>{e(r['why'])}</td></tr>"
                               for r in t["regions"]) + "</table>")
    if report["stages"]:
        out.append("<h2>Stages</h2><table><tr><th>stage</th><th>seconds</th></tr>" +
                   "".join(f"<tr><td>{e(s['name'])}</td><td>{s['seconds']:.3f}</td></tr>" for s in report["stages"]) +
                   "</table>")
    out.append("</body></html>")
    return "\n".join(out)
