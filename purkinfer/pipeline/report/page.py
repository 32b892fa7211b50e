"""The HTML of a report: one self-contained file (plotly.js embedded from the plotly package,
figures as base64 PNG, data as JSON inside the page); every text from the folder is
HTML-escaped and every JSON block is escaped for a ``<script>`` element, so nothing a folder
holds runs when the page opens."""

from __future__ import annotations

import base64
import html
import json
import math
import shlex

import numpy as np

from .folder import Content

#: Colour scales per unit: times and differences, probabilities.
SCALES = {"ms": "Jet", "": "Viridis"}

TITLES = {
    "inference": "Inference",
    "predict": "Posterior predictive",
    "twin": "Digital twin",
    "twin_particles": "Digital twins of posterior particles",
    "virtual_patient": "Virtual patient",
    "cohort": "Cohort",
}

STYLE = """
body{font-family:system-ui,-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:0 auto;max-width:1280px;
  padding:0 16px;color:#222}
h1{font-size:1.5em;margin:.6em 0 .2em} h2{font-size:1.2em;margin:1.2em 0 .4em;border-bottom:1px solid #ddd}
pre{background:#f5f5f5;padding:8px;white-space:pre-wrap;word-break:break-all}
table{border-collapse:collapse;font-size:.9em} td,th{border:1px solid #ddd;padding:2px 6px;text-align:left}
th.sortable{cursor:pointer;background:#f0f0f0} th.sortable:after{content:" \\2195";color:#999}
td.num{text-align:right;font-variant-numeric:tabular-nums}
#heart3d{width:100%;height:640px} #ecg12{width:100%;height:620px}
.note{color:#555;font-size:.9em} figure{margin:8px 0} figure img{max-width:100%;border:1px solid #eee}
label{font-weight:600}
"""

SCRIPT = """
(function(){
  var data = JSON.parse(document.getElementById('report-data').textContent);
  var config = {responsive: true, displaylogo: false, typesetMath: false};
  function hover(values, unit){
    return values.map(function(v){ return v.toFixed(unit === '' ? 3 : 2) + (unit ? ' ' + unit : ''); });
  }
  var heart = document.getElementById('heart3d');
  if (heart && data.heart) {
    var h = data.heart, f0 = h.fields[0];
    var mesh = {type: 'mesh3d', x: h.x, y: h.y, z: h.z, i: h.i, j: h.j, k: h.k, intensity: f0.values,
      intensitymode: 'vertex', colorscale: f0.scale, cmin: f0.cmin, cmax: f0.cmax, customdata: h.nodes,
      text: hover(f0.values, f0.unit), name: 'heart surface', showlegend: true, flatshading: false,
      hovertemplate: 'node %{customdata}<br>%{text}<extra></extra>',
      colorbar: {title: {text: f0.unit ? f0.unit : 'probability'}, len: 0.8}};
    var traces = [mesh].concat(h.points);
    var layout = {margin: {l: 0, r: 0, t: 30, b: 0}, title: {text: f0.label}, legend: {x: 0, y: 1},
      scene: {aspectmode: 'data', xaxis: {title: {text: 'x (mm)'}}, yaxis: {title: {text: 'y (mm)'}},
        zaxis: {title: {text: 'z (mm)'}}}};
    Plotly.newPlot(heart, traces, layout, config);
    var select = document.getElementById('field');
    select.addEventListener('change', function(){
      var f = h.fields[select.selectedIndex];
      Plotly.restyle(heart, {intensity: [f.values], text: [hover(f.values, f.unit)], cmin: [f.cmin], cmax: [f.cmax],
        colorscale: [f.scale], 'colorbar.title.text': [f.unit ? f.unit : 'probability']}, [0]);
      Plotly.relayout(heart, {'title.text': f.label});
      heart.setAttribute('data-field', f.key);
    });
    heart.setAttribute('data-field', f0.key);
  }
  var ecg = document.getElementById('ecg12');
  if (ecg && data.ecg) { Plotly.newPlot(ecg, data.ecg.data, data.ecg.layout, config); }
  document.querySelectorAll('table.sortable').forEach(function(table){
    table.querySelectorAll('th').forEach(function(th, col){
      th.classList.add('sortable');
      th.addEventListener('click', function(){
        var body = table.tBodies[0], rows = Array.prototype.slice.call(body.rows);
        var dir = th.getAttribute('data-dir') === 'asc' ? -1 : 1;
        table.querySelectorAll('th').forEach(function(o){ o.removeAttribute('data-dir'); });
        th.setAttribute('data-dir', dir === 1 ? 'asc' : 'desc');
        rows.sort(function(a, b){
          var x = a.cells[col].getAttribute('data-sort'), y = b.cells[col].getAttribute('data-sort');
          var nx = parseFloat(x), ny = parseFloat(y);
          if (!isNaN(nx) && !isNaN(ny) && String(nx) === x.trim() && String(ny) === y.trim()) return dir * (nx - ny);
          if (!isNaN(nx) && !isNaN(ny)) return dir * (nx - ny);
          return dir * x.localeCompare(y);
        });
        rows.forEach(function(r){ body.appendChild(r); });
      });
    });
  });
  document.body.setAttribute('data-ready', '1');
})();
"""


def esc(text) -> str:
    """``text`` as HTML-escaped markup (quotes included)."""
    return html.escape(str(text), quote=True)


def script_json(data) -> str:
    r"""JSON for an embedded ``<script type="application/json">``: ``<``, ``>`` and ``&`` as
    ``\u`` escapes, so no text in it can close the element or open another."""
    text = json.dumps(data, separators=(",", ":"), allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    """``(dotted key, value)`` of a nested dict; lists of scalars stay one value."""
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += flatten(v, key + ".") if v else [(key, "{}")]
        else:
            out.append((key, v))
    return out


def _cell(value) -> str:
    """A table cell: numbers right-aligned with 6 significant digits shown and the exact value in
    ``data-value``; everything else escaped text."""
    if isinstance(value, bool) or value is None:
        return f'<td data-value="{esc(json.dumps(value))}">{esc(json.dumps(value))}</td>'
    if isinstance(value, (int, float)):
        exact = json.dumps(value) if math.isfinite(value) else str(value)
        return f'<td class="num" data-value="{esc(exact)}">{esc(format(value, ".6g"))}</td>'
    if isinstance(value, list):
        text = ", ".join(format(v, ".6g") if isinstance(v, float) else str(v) for v in value)
        return f'<td data-value="{esc(json.dumps(value))}">[{esc(text)}]</td>'
    return f"<td>{esc(value)}</td>"


def key_value_table(table_id: str, d: dict) -> str:
    """A two-column table of a nested dict (rows carry ``data-key``)."""
    rows = "".join(f'<tr data-key="{esc(k)}"><th>{esc(k)}</th>{_cell(v)}</tr>' for k, v in flatten(d))
    return f'<table id="{esc(table_id)}"><tbody>{rows}</tbody></table>'


def _heart_data(content: Content) -> dict | None:
    s = content.surface
    if s is None or not content.fields:
        return None
    p = np.round(s.points, 2)
    fields = []
    for f in content.fields:
        v = np.round(np.asarray(f.values, float), 4)
        lo, hi = float(v.min()), float(v.max())
        fields.append(
            {
                "key": f.key,
                "label": esc(f.label),
                "unit": f.unit,
                "values": v.tolist(),
                "cmin": lo,
                "cmax": hi if hi > lo else lo + 1.0,
                "scale": "RdBu" if f.key.startswith("lat_difference") else SCALES.get(f.unit, "Viridis"),
            }
        )
    return {
        "x": p[:, 0].tolist(),
        "y": p[:, 1].tolist(),
        "z": p[:, 2].tolist(),
        "i": s.triangles[:, 0].tolist(),
        "j": s.triangles[:, 1].tolist(),
        "k": s.triangles[:, 2].tolist(),
        "nodes": s.nodes.tolist(),
        "fields": fields,
        "points": [_points_trace(q, n) for n, q in enumerate(content.points)],
    }


def _points_trace(q, n: int) -> dict:
    pts = np.round(np.asarray(q.points, float), 2)
    values = np.asarray(q.values, float)
    nodes = q.nodes if q.nodes is not None else np.full(len(pts), -1)
    unit = f" {q.unit}" if q.unit else ""
    text = [f"node {int(a)}<br>{esc(q.label)}: {b:.3f}{unit}" for a, b in zip(nodes, values)]
    if q.lines:  # a network: its polylines, then its PMJs as markers
        xs, ys, zs = [], [], []
        for line in q.lines:
            for c, axis in ((xs, 0), (ys, 1), (zs, 2)):
                c.extend(pts[np.asarray(line), axis].tolist() + [None])
        pmj = np.asarray(q.pmj if q.pmj is not None else np.ones(len(pts), bool))
        return _network(q, pts, xs, ys, zs, pmj, text)
    return {
        "type": "scatter3d",
        "mode": "markers",
        "name": esc(q.name),
        "x": pts[:, 0].tolist(),
        "y": pts[:, 1].tolist(),
        "z": pts[:, 2].tolist(),
        "marker": {
            "size": 4,
            "color": np.round(values, 4).tolist(),
            "colorscale": "Hot",
            "showscale": False,
            "line": {"width": 1, "color": "#000"},
        },
        "hovertext": text,
        "hoverinfo": "text",
    }


def _network(q, pts, xs, ys, zs, pmj, text):
    """A network as one trace: its polylines (``None`` between chains) and then its PMJ markers."""
    return {
        "type": "scatter3d",
        "mode": "lines+markers",
        "name": esc(q.name),
        "x": xs + pts[pmj, 0].tolist(),
        "y": ys + pts[pmj, 1].tolist(),
        "z": zs + pts[pmj, 2].tolist(),
        "line": {"color": "#333", "width": 3},
        "marker": {"size": [0] * len(xs) + [4] * int(pmj.sum()), "color": "#111", "symbol": "diamond"},
        "hovertext": [""] * len(xs) + [t + "<br>PMJ" for t, m in zip(text, pmj) if m],
        "hoverinfo": "text",
    }


def _ecg_figure(content: Content) -> dict | None:
    """The 12-lead overlay as plotly JSON: a grid of 4 columns of leads sharing the time axis, each
    trace drawn in its lead's axes, bands as filled areas. Written as plain JSON (the figure format
    plotly.js reads), so the page costs no plotly figure objects in Python."""
    if not content.ecgs:
        return None
    leads = []
    for t in content.ecgs:
        leads += [lead for lead in t.leads if lead not in leads]
    cols = 4
    rows = max(1, math.ceil(len(leads) / cols))
    gap_x, gap_y = 0.04, 0.08
    width, height = (1 - gap_x * (cols - 1)) / cols, (1 - gap_y * (rows - 1)) / rows
    layout = {
        "margin": {"l": 40, "r": 10, "t": 40, "b": 40},
        "legend": {"orientation": "h", "y": -0.08},
        "plot_bgcolor": "white",
        "annotations": [],
    }
    axis_style = {"gridcolor": "#e5e5e5", "zerolinecolor": "#c8c8c8", "showline": False}
    for k, lead in enumerate(leads):
        r, c = divmod(k, cols)
        x0, y1 = c * (width + gap_x), 1 - r * (height + gap_y)
        suffix = "" if k == 0 else str(k + 1)
        layout[f"xaxis{suffix}"] = {
            **axis_style,
            "domain": [x0, x0 + width],
            "anchor": f"y{suffix}",
            **({"matches": "x"} if k else {}),
            **({"title": {"text": "time (ms)"}} if r == rows - 1 else {}),
        }
        layout[f"yaxis{suffix}"] = {**axis_style, "domain": [y1 - height, y1], "anchor": f"x{suffix}"}
        layout["annotations"].append(
            {
                "text": esc(lead),
                "x": x0 + width / 2,
                "y": y1,
                "xref": "paper",
                "yref": "paper",
                "xanchor": "center",
                "yanchor": "bottom",
                "showarrow": False,
                "font": {"size": 14},
            }
        )
    palette = ["#000000", "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
    traces = []
    for n, t in enumerate(content.ecgs):
        color = palette[n % len(palette)]
        x = np.round(t.time_ms, 3).tolist()
        for k, lead in enumerate(leads):
            if lead not in t.leads:
                continue
            axes = {"xaxis": "x" if k == 0 else f"x{k + 1}", "yaxis": "y" if k == 0 else f"y{k + 1}"}
            li = t.leads.index(lead)
            common = {"type": "scatter", "x": x, "mode": "lines", "legendgroup": f"t{n}", **axes}
            if t.band is not None:
                upper = np.round(t.band[1, li], 5).tolist()
                traces.append(
                    {**common, "y": upper, "line": {"width": 0}, "name": "5-95 % band", "showlegend": False, "hoverinfo": "skip"}
                )
                traces.append(
                    {
                        **common,
                        "y": np.round(t.band[0, li], 5).tolist(),
                        "line": {"width": 0},
                        "fill": "tonexty",
                        "fillcolor": "rgba(31,119,180,0.25)",
                        "name": "5-95 % band",
                        "showlegend": k == 0,
                        "hoverinfo": "skip",
                    }
                )
            traces.append(
                {
                    **common,
                    "y": np.round(t.data[li], 5).tolist(),
                    "line": {"color": color, "width": 1.4},
                    "name": esc(t.name),
                    "showlegend": k == 0,
                }
            )
    return {"data": traces, "layout": layout}


def render(content: Content) -> str:
    """The report page of ``content`` (HTML text)."""
    from plotly.offline import get_plotlyjs

    s = content.summary
    subject = s.get("subject", "")
    title = TITLES.get(content.kind, content.kind)
    head = f"{title}: {subject}" if subject else title
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{esc(head)} - purkinfer report</title>",
        f"<style>{STYLE}</style>",
        "</head><body>",
        f"<h1>{esc(head)}</h1>",
        (
            f'<p class="note">Run folder <code id="folder">{esc(content.folder.name)}</code>, '
            f'kind <code id="kind">{esc(content.kind)}</code>.</p>'
        ),
    ]
    parts.append("<h2>Command</h2>")
    if content.command:
        parts.append(f'<pre id="command">{esc(shlex.join(str(a) for a in content.command))}</pre>')
    else:
        parts.append('<p class="note" id="command">Not recorded (the run was not started by the purkinfer command line).</p>')
    heart = _heart_data(content)
    if heart is not None:
        options = "".join(
            f'<option value="{esc(f.key)}">{esc(f.label)} ({esc(f.unit or "probability")})</option>' for f in content.fields
        )
        parts += [
            "<h2>Heart</h2>",
            f'<p><label for="field">Field</label> <select id="field">{options}</select></p>',
            '<div id="heart3d"></div>',
            (
                f'<p class="note" id="surface-note">{esc(content.surface.describe())} Drag to rotate, scroll to zoom, '
                "hover a vertex to read its node and value; click legend entries to show or hide the markers and networks.</p>"
            ),
        ]
    for note in content.notes:
        parts.append(f'<p class="note">{esc(note)}</p>')
    ecg = _ecg_figure(content)
    if ecg is not None:
        parts += ["<h2>12-lead ECG</h2>", '<div id="ecg12"></div>']
    if content.cohort is not None:
        parts += ["<h2>Cohort table</h2>", _cohort_table(content.cohort)]
    if content.links:
        items = "".join(f'<li><a href="{esc(href)}">{esc(text)}</a></li>' for text, href in content.links)
        parts += ["<h2>Reports</h2>", f'<ul id="links">{items}</ul>']
    for caption, path in content.images:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        parts.append(
            f'<figure><img alt="{esc(caption)}" src="data:image/png;base64,{data}"><figcaption>{esc(caption)} '
            f"(<code>{esc(path.name)}</code>)</figcaption></figure>"
        )
    for n, (caption, table) in enumerate(content.tables):
        parts += [f"<h2>{esc(caption)}</h2>", key_value_table(f"table-{n}", table)]
    if s:
        parts += ["<h2>Settings and summary (summary.json)</h2>", key_value_table("summary", s)]
    data = {"heart": heart, "ecg": ecg}
    parts += [
        f'<script type="application/json" id="report-data">{script_json(data)}</script>',
        f"<script>{get_plotlyjs()}</script>",
        f"<script>{SCRIPT}</script>",
        "</body></html>",
        "",
    ]
    return "\n".join(parts)


def _cohort_table(table: dict) -> str:
    cols = table["columns"]
    j = cols.index("job")
    head = "".join(f"<th>{esc(c)}</th>" for c in cols)
    body = []
    for row, link in zip(table["rows"], table["links"]):
        cells = []
        for k, v in enumerate(row):
            text = esc(v)
            if k == j and link:
                text = f'<a href="{esc(link)}">{text}</a>'
            num = _is_number(v)
            cells.append(f'<td data-sort="{esc(v)}"{" class=num" if num else ""}>{text}</td>')
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f'<table id="cohort" class="sortable"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'


def _is_number(v: str) -> bool:
    try:
        return math.isfinite(float(v))
    except ValueError:
        return False
