"""The campaign report's jinja2 template (kept in Python so it ships with the package)."""

CAMPAIGN_HTML = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>{{ title }}</title>
<style>
body { font-family: system-ui, sans-serif; margin: 2em; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; }
th { background: #f2f2f2; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.passed { color: #1a7f37; font-weight: bold; } .failed { color: #cf222e; font-weight: bold; }
.error { color: #9a6700; font-weight: bold; } .aborted { color: #57606a; font-weight: bold; }
.status-fail, .status-missing { background: #ffebe9; }
.status-not_applicable { color: #57606a; font-style: italic; }
img { max-width: 100%; border: 1px solid #ddd; }
</style></head><body>
<h1>{{ title }}</h1>
<p>{{ runs|length }} runs:
{% for o, n in counts.items() %}<span class="{{ o }}">{{ n }} {{ o }}</span>
{%- if not loop.last %}, {% endif %}{% endfor %}</p>

<h2>Runs</h2>
<table><tr><th>run</th><th>scenario</th><th>controller</th><th>back-end</th><th>mode</th>
<th>seed</th><th>params</th><th>outcome</th>{% for k in key_metrics %}<th>{{ k }}</th>{% endfor %}
<th>reasons</th></tr>
{% for r in runs %}<tr>
<td><a href="#run-{{ r.run_id }}">{{ r.run_id }}</a></td><td>{{ r.scenario }}</td>
<td>{{ r.controller }}</td><td>{{ r.backend }}</td><td>{{ r.mode }}</td>
<td>{{ r.seed if r.seed is not none else "" }}</td>
<td>{% for k, v in r.params|dictsort %}{{ k }}={{ v }} {% endfor %}</td>
<td class="{{ r.outcome.value }}">{{ r.outcome.value }}</td>
{% for k in key_metrics %}<td class="num">{{ fmt(r.metrics.get(k)) }}</td>{% endfor %}
<td>{{ r.verdict.reasons|join("; ") }}</td></tr>
{% endfor %}</table>

{% if comparison %}
<h2>{{ comparison.title }}</h2>
<p>Mean over runs (n) of <code>{{ comparison.metric }}</code>{% if comparison.reference %};
{{ comparison.reference_label }} in brackets{% endif %}.</p>
<table><tr><th>scenario</th>{% for c in comparison_controllers %}<th>{{ c }}</th>{% endfor %}</tr>
{% for sc in comparison_scenarios %}<tr><td>{{ sc }}</td>
{% for c in comparison_controllers %}{% set cell = comparison_cells.get((sc, c)) %}
<td class="num">{% if cell %}{{ fmt(cell.mean) }} (n={{ cell.n }})
{%- if cell.failed %}, {{ cell.failed }} undefined{% endif %}{% endif %}
{% if cell and cell.reference is not none %} [{{ fmt(cell.reference) }}]{% endif %}</td>{% endfor %}
</tr>{% endfor %}</table>
{% endif %}

<h2>Criteria per run</h2>
{% for r in runs %}
<h3 id="run-{{ r.run_id }}">{{ r.run_id }} — {{ r.scenario }} / {{ r.case_name() }}
<span class="{{ r.outcome.value }}">{{ r.outcome.value }}</span></h3>
{% if r.verdict.error %}<p class="{{ r.outcome.value }}">{{ r.verdict.error }}</p>{% endif %}
<table><tr><th>criterion</th><th>value</th><th>limit</th><th>status</th><th>reason</th></tr>
{% for c in r.verdict.results %}<tr class="status-{{ c.status }}"><td>{{ c.name }}</td>
<td class="num">{{ fmt(c.value) }} {{ c.unit or "" }}</td><td>{{ limit_text(c) }}</td>
<td>{{ c.status }}</td><td>{{ c.reason or "" }}</td></tr>
{% endfor %}</table>
{% if r.trace_dir %}<p>trace: <code>{{ r.trace_dir }}</code></p>{% endif %}
{% for p in r.plots %}{% if p.suffix == ".png" %}<p><a href="{{ rel(p) }}">
<img src="{{ rel(p) }}" alt="plots of {{ r.run_id }}"></a></p>
{% else %}<p><a href="{{ rel(p) }}">{{ p.name }}</a></p>{% endif %}{% endfor %}
{% endfor %}
</body></html>
"""
