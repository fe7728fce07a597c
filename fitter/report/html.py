"""Self-contained HTML: one page per fit (images embedded as base64 PNG) and a batch index."""
from __future__ import annotations

import base64
import html
import json
import os
import stat
from pathlib import Path

import numpy as np

from ..fit.adequacy import TYPICAL_MEANING
from ..fit.result import profile_bar, profiled, typical_median
from ..runtime.atomic import write_text

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1200px;
color:#222;padding:0 1em}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left}
th{background:#f4f4f4}td.num{font-family:ui-monospace,Menlo,monospace;text-align:right;white-space:nowrap}
.scroll{overflow-x:auto;max-width:100%}pre{white-space:pre-wrap;overflow-wrap:anywhere}
.warn{background:#fff4e5;border-left:4px solid #f0a020;padding:.4em .8em;margin:.3em 0}
img{max-width:100%;border:1px solid #eee}figure{margin:1em 0}figcaption{font-size:.85em;color:#555}
th.sortable{cursor:pointer}th.sortable:after{content:" \\2195";color:#aaa}
"""

SORT_JS = """
document.querySelectorAll('th.sortable').forEach(function(th){th.addEventListener('click',function(){
var t=th.closest('table'),i=Array.prototype.indexOf.call(th.parentNode.children,th),b=t.tBodies[0];
var asc=th.dataset.asc!=='1';th.dataset.asc=asc?'1':'0';
var rows=Array.prototype.slice.call(b.rows);rows.sort(function(a,c){
var x=parseFloat(a.cells[i].dataset.v),y=parseFloat(c.cells[i].dataset.v);
if(isNaN(x)||isNaN(y)){x=a.cells[i].textContent;y=c.cells[i].textContent;return asc?(x>y?1:-1):(x<y?1:-1);}
return asc?x-y:y-x;});rows.forEach(function(r){b.appendChild(r);});});});
"""

def e(value) -> str:
    """The one escaping helper: every value that reaches a page goes through it (or :func:`num`)."""
    return html.escape(str(value), quote=True)


def num(value, spec: str = ".6g") -> str:
    """A number formatted by ``spec`` and escaped; anything that is not a real number is escaped as
    text (a fit file edited to hold markup where a number belongs shows the markup, inert)."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        try:
            return e(format(value, spec))
        except (ValueError, TypeError):
            return e(format(float(value), "g"))
    return e(value)


MAX_IMAGE = 16 << 20  # bytes: fitter's own figures are under 1 MB
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def data_uri(png: Path) -> str:
    """The PNG at ``png`` as a data URI, or "" (no picture) when it is not a regular PNG file of at
    most :data:`MAX_IMAGE` bytes: a path read from a manifest may name any file (``/dev/zero``, a
    private key), and only a picture fitter drew belongs in a page."""
    try:
        fd = os.open(png, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return ""
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_IMAGE:
            return ""
        blob = f.read(MAX_IMAGE + 1)
    if len(blob) > MAX_IMAGE or not blob.startswith(PNG_MAGIC):
        return ""
    return "data:image/png;base64," + base64.b64encode(blob).decode("ascii")


def _values(v) -> list:
    return [] if v is None else [float(x) for x in np.atleast_1d(np.asarray(v, float))]


def _fmt(x, digits=6) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}g}"


def param_rows(result) -> str:
    """One row per value: a per-channel parameter gets a row per channel (its name spans them), so
    no cell packs three numbers that wrap at a narrow width."""
    rows = []
    for name, p in result.parameters.items():
        value = _values(p.value)
        n = len(value)
        stderr = _values(p.stderr)
        post = p.posterior or {}
        med, lo, hi = (_values(post.get(k)) for k in ("median", "p16", "p84"))
        bound = ""
        at_bounds = result.constrained() if hasattr(result, "constrained") else {}  # a FitResult's, by duck type
        held = [c for c in at_bounds.values() if c["name"] == name or c["name"].startswith(name + "[")]
        if held:
            bound = " (" + "; ".join(c["text"] for c in held) + ")"
        elif p.at_bound and any(p.at_bound):
            bound = " (at a bound)"
        if p.vary and not p.determined:
            bound += f" (not determined: trades off with {', '.join(p.tradeoff) or 'others'})"
        channels = list(result.channels) if n == len(result.channels) and n > 1 else [""] * n
        for i in range(n):
            if not p.vary:
                err = "fixed"
            elif i < len(stderr) and stderr[i] is not None and np.isfinite(stderr[i]):
                limits = profiled(p, i)
                err = _fmt(stderr[i], 3) if limits is None else f"{profile_bar(p, value[i], limits)} (profile)"
            elif not p.determined:
                err = "not determined"
            else:
                err = _fmt(None)
            post_txt = f"{_fmt(med[i], 5)} [{_fmt(lo[i], 5)}, {_fmt(hi[i], 5)}]" if i < len(med) else "-"
            head = (f"<td rowspan={n}>{e(name)}</td>" if i == 0 else "")
            tail = (f"<td class=num rowspan={n}>[{num(p.min, 'g')}, {num(p.max, 'g')}]{e(bound)}</td>"
                    f"<td rowspan={n}>{e(p.units or '')}</td>" if i == 0 else "")
            rows.append(f"<tr>{head}<td>{e(channels[i])}</td><td class=num>{e(_fmt(value[i]))}</td>"
                        f"<td class=num>{e(err)}</td><td class=num>{e(post_txt)}</td>{tail}</tr>")
    return "\n".join(rows)


PARAM_HEAD = ("<tr><th>parameter</th><th>channel</th><th>value</th><th>std. error (Laplace; profile limits where it fails)</th>"
              "<th>posterior median [16%, 84%]</th><th>bounds</th><th>units</th></tr>")


def param_table(result) -> str:
    """The parameter table (report and notebook), scrolling sideways in a narrow window."""
    return f"<div class=scroll><table><thead>{PARAM_HEAD}</thead><tbody>\n{param_rows(result)}\n</tbody></table></div>"


def fit_page(result, images: dict, presets: list, out_dir: Path, name: str, notes=()) -> str:
    """The HTML text of one fit's report.  ``images``: {caption: png path}; ``presets``: paths."""
    warnings = list(result.warnings) + list(notes)
    pl = result.plausibility or {}
    typical = result.typical_error
    metric_rows = ("" if typical is None else
                   f"<tr><td>typical error</td><td class=num>{num(100 * typical[0], '.3g')}%</td><td>"
                   f"{e(TYPICAL_MEANING)}; 90th percentile {num(100 * typical[1], '.3g')}%</td></tr>") + "".join(
        f"<tr><td>{e(k)}</td><td class=num>{num(v)}</td><td>root mean square residual of the {e(k)} loss"
        f"{': each residual over its datum, so the darkest samples rule it' if k == 'relative' else ''}</td></tr>"
        for k, v in result.metrics.items())
    conv = "".join(f"<tr><td>{e(k)}</td><td>{e(str(v))}</td></tr>" for k, v in (result.conventions or {}).items())
    solver = result.solver
    figs = "".join(f'<figure><img src="{data_uri(p)}" alt="{e(cap)}"><figcaption>{e(cap)}</figcaption></figure>'
                   for cap, p in images.items())
    links = "".join(f'<li><a href="{e(Path(p).name)}">{e(Path(p).name)}</a></li>' for p in presets) or \
        "<li>none written (use --export)</li>"
    fidelity = [*((result.extra or {}).get("preset_fidelity") or []), *((result.extra or {}).get("preset_renders") or [])]
    if fidelity:
        links += "</ul><p>How faithful each is (relative RMS error of pi rho cos(theta_i) over the hemisphere " \
                 "where it approximates the fit):</p><ul>" + "".join(f"<li>{e(x)}</li>" for x in fidelity)
    warn_html = "".join(f'<div class="warn">{e(w)}</div>' for w in warnings) or "<p>none</p>"
    post = (result.extra or {}).get("posterior")
    post_html = ""
    if post:
        d = post["diagnostics"]
        tau = d.get("tau") or [float("nan")]
        post_html = (f"<h2>Posterior (emcee)</h2><p>{num(d.get('walkers'), 'd')} walkers x {num(d.get('steps'), 'd')}"
                     f" steps, discard {num(d.get('discard'), 'd')}, thin {num(d.get('thin'), 'd')}, acceptance "
                     f"{num(d.get('acceptance_fraction'), '.3f')}, effective samples "
                     f"{num(d.get('effective_samples'), '.0f')}, max tau {num(max(tau), '.1f')}; "
                     f"{e(d.get('meaning', ''))}</p>")
    spectral = (result.extra or {}).get("spectral")
    colour = (result.extra or {}).get("colour")
    spec_html = ""
    if spectral and colour:
        spec_html = (f"<h2>Spectral reduction</h2><p>{e(spectral['method'])}, {num(spectral['bands'])} bands "
                     f"{num(spectral['range_nm'][0], 'g')}-{num(spectral['range_nm'][1], 'g')} nm -> "
                     f"{e(colour['space_description'])}, "
                     f"illuminant {e(colour['illuminant'])}, CIE {e(colour['observer'])} degree observer, "
                     f"{e(colour['adaptation'])} adaptation</p>")
    trust_html = _trust_section(result)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>fitter report: {e(name)}</title><style>{CSS}</style></head>
<body>
<h1>{e(name)}: {e(result.model)}</h1>
<p><code>{e(result.formula)}</code></p>
<p>Source <code>{e(result.data.get('path'))}</code> ({e(result.data.get('format'))},
{num(result.data.get('samples'), ',')} samples, file sha256 <code>{e(str(result.data.get('file_sha256') or 'not recorded'))}</code>,
data sha256 <code>{e(str(result.data.get('sha256'))[:16])}</code>);
channels {e(', '.join(result.channels))}; colour space {e(result.colour_space)}.
Loss <b>{e(result.loss)}</b> ({e(result.loss_definition)}){', robust ' + e(result.robust) if result.robust else ''};
solver {e(solver.get('name'))}, {'converged' if solver.get('converged') else '<b>NOT converged</b>'} in
{num(solver.get('iterations'))} iterations, {num(solver.get('seconds', 0), '.2f')} s.</p>
{trust_html}
<h2>Warnings</h2>{warn_html}
<h2>Parameters</h2>
{param_table(result)}
{_correlation_section(result)}
<h2>Metrics</h2><table><tbody>{metric_rows}</tbody></table>
<p>Plausibility: non-negative {e(pl.get('non_negative'))}, reciprocal {e(pl.get('reciprocal'))},
energy-conserving {e(pl.get('energy_conserving'))} (max directional albedo {num(pl.get('max_albedo', float('nan')), '.4g')}).</p>
{post_html}{spec_html}
<h2>Figures</h2>{figs}
<h2>Presets</h2><ul>{links}</ul>
<h2>Conventions</h2><table><tbody>{conv}</tbody></table>
<h2>Provenance</h2><pre>{e(json.dumps(result.provenance, indent=2))}</pre>
</body></html>
"""


GRADE_STYLE = {"good": "#e8f5e9;border-left:4px solid #2e7d32", "questionable": "#fff4e5;border-left:4px solid "
               "#f0a020", "inadequate": "#fdecea;border-left:4px solid #c62828"}


def _correlation_section(result) -> str:
    """The strongest parameter correlations (|C| >= 0.1), as the terminal report lists them."""
    pairs = result.correlated_pairs(0.1)
    if not pairs:
        return ""
    rows = "".join(f"<tr><td>{e(a)}</td><td>{e(b)}</td><td class=num>{num(c, '+.4f')}</td></tr>" for a, b, c in pairs)
    return ("<h2>Correlations</h2><p>From the model-based covariance; |C| below 0.1 not listed, strongest first.</p>"
            f"<table><thead><tr><th>parameter</th><th>with</th><th>C</th></tr></thead><tbody>{rows}</tbody></table>")


def _trust_section(result) -> str:
    """Verdict, goodness of fit and the noise model: what says whether the numbers can be trusted."""
    v = result.verdict or {}
    grade = str(v.get("grade", "n/a"))
    style = GRADE_STYLE.get(grade, "#f4f4f4")
    reasons = "".join(f"<li>{e(r)}</li>" for r in v.get("reasons", []))
    tries = "".join(f"<li>{e(t)}</li>" for t in v.get("suggestions", []))
    notes = "".join(f"<p>note: {e(n)}</p>" for n in v.get("notes") or [])
    st = result.statistics or {}
    rows = "".join(f"<tr><td>{e(k)}</td><td class=num>{num(st[k])}</td></tr>"
                   for k in ("ndata", "nvarys", "nfree", "chisqr", "redchi", "aic", "bic") if k in st)
    checks = "".join(f"<tr><td>{e(k)}</td><td class=num>{num(val)}</td></tr>"
                     for k, val in (v.get("checks") or {}).items())
    noise = result.noise or {}
    from ..fit.result import _noise_text

    return (f"<h2>Can I trust this fit?</h2><div style=\"background:{style};padding:.5em 1em\"><b>verdict: "
            f"{e(grade)}</b>{'<ul>' + reasons + '</ul>' if reasons else ''}"
            f"{'<p>try:</p><ul>' + tries + '</ul>' if tries else ''}{notes}</div>"
            f"<p>noise model: {e(_noise_text(noise, result.channels)) if noise else 'n/a'}</p>"
            f"<table><tbody>{rows}</tbody></table>"
            f"{'<h3>checks</h3><table><tbody>' + checks + '</tbody></table>' if checks else ''}")


def result_view(result) -> str:
    """A notebook's view of a fit result: the parameter table, the verdict and the goodness of fit
    (IPython shows a ``FitResult`` with it once ``fitter`` is imported)."""
    grade = (result.verdict or {}).get("grade", "?")
    reasons = "; ".join((result.verdict or {}).get("reasons", []))
    return (f"<p><b>{e(result.model)}</b> on <code>{e(result.data.get('path'))}</code>: verdict <b>{e(grade)}</b>"
            f"{' (' + e(reasons) + ')' if reasons else ''}; redchi {num(result.redchi, '.4g')}, "
            f"AIC {num(result.aic, '.6g')}, BIC {num(result.bic, '.6g')}</p>" + param_table(result))


def write_fit_page(path, *args, **kwargs) -> Path:
    return write_text(path, fit_page(*args, **kwargs))


def _shown(value, spec) -> str:
    """A table cell's text: blank for a number that is missing or not finite (a failed fit's row
    shows its message, not a line of nan)."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return ""
    return num(value, spec)


def _sweeps_section(sweeps: dict) -> str:
    if not sweeps:
        return ""
    figs = "".join(f'<figure><img src="{data_uri(p)}" alt="sweep of {e(label)}"><figcaption>{e(label)}: every model '
                   "fitted to it, best first, over the data</figcaption></figure>" for label, p in sweeps.items())
    return f"<h2>Sweeps</h2>{figs}"


def index_page(rows: list[dict], title: str = "fitter batch", sweeps: dict | None = None) -> str:
    """One row per fit: ``{"name", "report" (relative href), "thumbnail" (png path or None),
    "model", "status", "metrics": {...}, "message"}``; metric columns sort on click.  ``sweeps``:
    ``{input file name: png}``, one overlay of the models of each sweep, below the table."""
    metric_names = sorted({k for r in rows if isinstance(r.get("metrics"), dict) for k in r["metrics"]})
    head = "".join(f'<th class="sortable">{e(m)}</th>' for m in metric_names)
    body = []
    for r in rows:
        uri = data_uri(r["thumbnail"]) if r.get("thumbnail") else ""
        thumb = f'<img src="{uri}" style="height:64px">' if uri else ""
        link = f'<a href="{e(r["report"])}">{e(r["name"])}</a>' if r.get("report") else e(r["name"])
        metrics = r["metrics"] if isinstance(r.get("metrics"), dict) else {}
        cells = "".join(f'<td class=num data-v="{num(metrics.get(m, float("nan")), ".17g")}">'
                        f'{_shown(metrics.get(m), ".4g")}</td>' for m in metric_names)
        rank = r.get("rank")
        grade = r.get("verdict")
        te = typical_median(r.get("typical_error"))
        te_cell = (f'<td class=num data-v="{num(float("nan") if te is None else te, ".17g")}">'
                   f'{"" if te is None else num(100 * te, ".3g") + "%"}</td>')
        ic = "".join(f'<td class=num data-v="{num(r.get(k, float("nan")), ".17g")}">{_shown(r.get(k), ".6g")}</td>'
                     for k in ("aic", "bic"))
        body.append(f"<tr><td>{thumb}</td><td>{link}</td><td>{e(r.get('model', ''))}</td>"
                    f"<td style=\"background:{GRADE_STYLE.get(str(grade), '#fff').split(';')[0]}\">"
                    f"{e(grade if grade is not None else '')}</td>{te_cell}{ic}"
                    f"<td data-v=\"{'nan' if rank is None else num(rank, 'g')}\">{'' if rank is None else num(rank, 'd')}"
                    f"{' (best)' if r.get('best') is True else ''}</td>"
                    f"<td>{e(r.get('status', ''))}</td>{cells}<td>{e(r.get('message', ''))}</td></tr>")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>{e(title)}</title><style>{CSS}</style></head><body>
<h1>{e(title)}</h1><p>{len(rows)} fits. Click a metric's header to sort.</p>
<div class=scroll><table><thead><tr><th>sphere</th><th class="sortable">fit</th><th class="sortable">model</th>
<th class="sortable">verdict</th><th class="sortable" title="{e(TYPICAL_MEANING)}
(the metrics' relative RMS is ruled by the darkest samples)">typical error</th><th class="sortable">AIC</th><th class="sortable">BIC</th>
<th class="sortable">rank</th><th class="sortable">status</th>{head}<th>message</th></tr></thead>
<tbody>{''.join(body)}</tbody></table></div>
{_sweeps_section(sweeps or {})}
<script>{SORT_JS}</script></body></html>
"""
