// bicycle-hil dashboard: vanilla JS, no dependencies. Data only ever reaches the page
// through textContent / attributes set by el(), never through innerHTML.
"use strict";

const TOKEN_KEY = "hil_token";
const TERMINAL = new Set(["passed", "failed", "error", "aborted", "interrupted"]);

function token() { return sessionStorage.getItem(TOKEN_KEY) || ""; }

function el(tag, attrs, ...children) {
  const n = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") n.className = v;
    else n.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children) {
    if (c === null || c === undefined) continue;
    n.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return n;
}

function flash(msg, kind) {
  const f = document.getElementById("flash");
  f.textContent = msg;
  f.className = kind || "error";
  f.hidden = !msg;
}

class ApiError extends Error {
  constructor(status, detail) { super(`${status}: ${detail}`); this.status = status; }
}

function detailText(body) {
  if (!body || body.detail === undefined) return "";
  const d = body.detail;
  if (Array.isArray(d)) return d.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("; ");
  return typeof d === "string" ? d : JSON.stringify(d);
}

async function api(path, opts = {}) {
  const headers = Object.assign({}, opts.headers || {});
  if (token()) headers["Authorization"] = "Bearer " + token();
  if (opts.json !== undefined) {
    headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(opts.json);
  }
  const res = await fetch(path, { method: opts.method || "GET", headers, body: opts.body });
  if (opts.raw) {
    if (!res.ok) throw new ApiError(res.status, res.statusText);
    return res;
  }
  const body = res.status === 204 ? null : await res.json().catch(() => null);
  if (!res.ok) {
    const text = detailText(body) || res.statusText;
    if (res.status === 401) flash("Enter a valid API token above (hil token create): " + text);
    else if (res.status === 403) flash("Your token's role may not do this: " + text);
    else flash(`${path}: ${res.status} ${text}`);
    throw new ApiError(res.status, text);
  }
  return body;
}

function fmt(v, digits = 4) {
  if (v === null || v === undefined) return "—";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toPrecision(digits);
  if (typeof v === "boolean") return v ? "true" : "false";
  return String(v);
}

function when(iso) {
  if (!iso) return "—";
  const d = new Date(iso);
  return isNaN(d) ? iso : d.toISOString().replace("T", " ").slice(0, 19) + "Z";
}

function badge(state) { return el("span", { class: "badge s-" + state }, state); }

function fill(tbodyParent, rows) {
  const tb = document.querySelector(tbodyParent + " tbody");
  tb.replaceChildren(...rows);
  if (!rows.length) {
    const cols = document.querySelectorAll(tbodyParent + " thead th").length || 1;
    tb.append(el("tr", {}, el("td", { colspan: cols, class: "muted" }, "nothing yet")));
  }
}

function every(ms, fn) {
  let stop = false;
  const loop = async () => {
    if (stop) return;
    let again = true;
    try { again = (await fn()) !== false; } catch (e) { again = !(e instanceof ApiError && e.status === 401); }
    if (again && !stop) setTimeout(loop, ms);
  };
  loop();
  return () => { stop = true; };
}

// --- token ----------------------------------------------------------------------------

function setupToken() {
  const input = document.getElementById("token");
  const who = document.getElementById("whoami");
  const show = () => { who.textContent = token() ? "token set for this tab" : "no token"; };
  document.getElementById("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    if (input.value.trim()) sessionStorage.setItem(TOKEN_KEY, input.value.trim());
    input.value = "";
    location.reload();
  });
  document.getElementById("token-clear").addEventListener("click", () => {
    sessionStorage.removeItem(TOKEN_KEY);
    location.reload();
  });
  show();
}

// --- rigs and campaigns tables ---------------------------------------------------------

function rigRow(r, wide) {
  const run = r.current_run_id ? el("a", { href: "/ui/runs/" + r.current_run_id }, "#" + r.current_run_id) : "—";
  const cells = [el("td", {}, r.name), el("td", {}, r.backend), el("td", {}, badge(r.state)),
    el("td", {}, run), el("td", {}, when(r.last_seen_at))];
  if (wide) cells.push(el("td", {}, r.port || "—"), el("td", {}, r.firmware_build || "—"));
  return el("tr", { "data-rig": r.name }, ...cells);
}

async function refreshRigs(wide) {
  const page = await api("/rigs?limit=500");
  fill("#rigs", page.items.map((r) => rigRow(r, wide)));
  const u = document.getElementById("rigs-updated");
  if (u) u.textContent = "updated " + new Date().toLocaleTimeString();
}

function verdictCounts(by) {
  const parts = [];
  for (const s of ["passed", "failed", "error", "aborted", "interrupted", "running", "queued"]) {
    if (by[s]) parts.push(el("span", { class: "badge s-" + s }, `${s} ${by[s]}`));
  }
  return parts;
}

function campaignRow(c) {
  const p = c.progress;
  const cancel = TERMINAL_CAMPAIGN.has(c.state) ? null
    : el("button", { type: "button", class: "operator danger", "data-cancel": c.id }, "cancel");
  return el("tr", { "data-campaign": c.id },
    el("td", {}, el("a", { href: "/ui/campaigns/" + c.id }, "#" + c.id)),
    el("td", {}, c.name), el("td", {}, badge(c.state)), el("td", {}, c.backend),
    el("td", {}, el("progress", { max: Math.max(p.total, 1), value: p.done }), ` ${p.done}/${p.total}`),
    el("td", {}, ...verdictCounts(p.by_state)), el("td", {}, when(c.created_at)), el("td", {}, cancel));
}
const TERMINAL_CAMPAIGN = new Set(["finished", "cancelled"]);

function wireCancel(table) {
  document.querySelector(table).addEventListener("click", async (ev) => {
    const b = ev.target.closest("button[data-cancel]");
    if (!b) return;
    b.disabled = true;
    try {
      await api(`/campaigns/${Number(b.dataset.cancel)}/cancel`, { method: "POST" });
      flash(`campaign ${b.dataset.cancel} cancelled`, "ok");
    } catch (_e) { b.disabled = false; }
  });
}

async function refreshCampaigns(limit) {
  const page = await api(`/campaigns?limit=${limit}`);
  fill("#campaigns", page.items.map(campaignRow));
}

// --- overview: start form -----------------------------------------------------------------

async function setupStartForm() {
  const cat = await api("/ui/api/catalog");
  const opt = (v, label) => el("option", { value: v }, label || v);
  document.getElementById("start-campaign").replaceChildren(
    ...cat.campaigns.map((c) => opt(c.name, c.description ? `${c.name} — ${c.description.slice(0, 60)}` : c.name)));
  document.getElementById("start-scenario").replaceChildren(...cat.scenarios.map((s) => opt(s)));
  document.getElementById("start-backend").replaceChildren(...cat.backends.map((b) => opt(b)));
  document.getElementById("start-controllers").replaceChildren(...cat.controllers.map((c) =>
    el("label", { class: "chip" }, el("input", { type: "checkbox", name: "controller", value: c }), c)));
  document.getElementById("start-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const f = ev.target;
    const what = f.querySelector("input[name=what]:checked").value;
    const body = { backend: f.backend.value, priority: Number(f.priority.value || 0) };
    if (what === "campaign") {
      body.campaign = f.campaign.value;
    } else {
      const ctls = [...f.querySelectorAll("input[name=controller]:checked")].map((i) => i.value);
      const sets = f.set.value.split(";").map((s) => s.trim()).filter(Boolean);
      body.definition = { name: "ui-" + f.scenario.value, scenarios: [f.scenario.value], set: sets,
        backend: f.backend.value };
      if (ctls.length) body.definition.controllers = ctls;
    }
    const btn = document.getElementById("start-submit");
    btn.disabled = true;
    try {
      const r = await api("/campaigns", { method: "POST", json: body });
      flash(`campaign ${r.id} started: ${r.runs} runs`, "ok");
      location.href = "/ui/campaigns/" + r.id;
    } catch (_e) { /* flashed */ } finally { btn.disabled = false; }
  });
}

// --- campaign page ------------------------------------------------------------------------

function failingText(run) {
  const v = run.verdict;
  if (!v || !v.results) return run.reasons && run.reasons.length ? run.reasons.join("; ") : "";
  return v.results.filter((r) => r.status === "fail").map((r) => r.name).join(", ");
}

async function campaignPage(id) {
  const cancel = document.getElementById("c-cancel");
  cancel.addEventListener("click", async () => {
    cancel.disabled = true;
    try { await api(`/campaigns/${id}/cancel`, { method: "POST" }); } catch (_e) { cancel.disabled = false; }
  });
  every(1500, async () => {
    const c = await api(`/campaigns/${id}`);
    const p = c.progress;
    document.getElementById("c-name").textContent = c.name;
    document.getElementById("c-state").replaceChildren(badge(c.state));
    const bar = document.getElementById("c-progress");
    bar.max = Math.max(p.total, 1); bar.value = p.done;
    document.getElementById("c-progress-text").textContent = `${p.done} / ${p.total} runs done`;
    document.getElementById("c-verdicts").replaceChildren(...verdictCounts(p.by_state));
    cancel.hidden = TERMINAL_CAMPAIGN.has(c.state);
    if (c.report) {
      for (const [id_, name] of [["c-report", "index.html"], ["c-junit", "junit.xml"]]) {
        const a = document.getElementById(id_);
        a.hidden = false; a.href = "#"; a.dataset.url = c.report[name];
      }
    }
    const comp = c.comparison;
    if (comp) {
      document.getElementById("c-comparison-section").hidden = false;
      const rows = [];
      for (const kind of ["regressions", "improvements"]) {
        for (const x of comp[kind] || []) rows.push(comparisonRow(kind, x));
      }
      fill("#c-comparison", rows);
    }
    const runs = await api(`/runs?campaign_id=${id}&limit=500`);
    fill("#c-runs", runs.items.map((r) => el("tr", { "data-run": r.id, "data-state": r.state },
      el("td", {}, el("a", { href: "/ui/runs/" + r.id }, "#" + r.id)),
      el("td", {}, r.scenario_name), el("td", {}, r.case), el("td", {}, badge(r.state)),
      el("td", {}, r.rig_name || "—"), el("td", {}, fmt(r.metrics.lean_rmse_deg)),
      el("td", { class: "reason" }, failingText(r)),
      el("td", {}, TERMINAL.has(r.state) ? null : el("button", { type: "button", class: "operator danger", "data-cancel-run": r.id }, "cancel")))));
    return !TERMINAL_CAMPAIGN.has(c.state);
  });
  document.querySelector("#c-runs").addEventListener("click", async (ev) => {
    const b = ev.target.closest("button[data-cancel-run]");
    if (!b) return;
    b.disabled = true;
    try { await api(`/runs/${Number(b.dataset.cancelRun)}/cancel`, { method: "POST" }); } catch (_e) { b.disabled = false; }
  });
  for (const id_ of ["c-report", "c-junit"]) {
    document.getElementById(id_).addEventListener("click", (ev) => { ev.preventDefault(); openBlob(ev.target.dataset.url); });
  }
}

function comparisonRow(kind, x) {
  return el("tr", { class: kind === "regressions" ? "regression" : "improvement" },
    el("td", {}, kind === "regressions" ? "regression" : "improvement"), el("td", {}, x.scenario),
    el("td", {}, x.controller), el("td", {}, x.metric), el("td", {}, fmt(x.baseline)),
    el("td", {}, fmt(x.current)), el("td", {}, fmt(x.delta)), el("td", {}, fmt(x.tolerance)));
}

// An authenticated download opened as a blob (a plain link cannot send the token).
async function openBlob(url) {
  const res = await api(url, { raw: true });
  const blob = await res.blob();
  window.open(URL.createObjectURL(blob), "_blank");
}

// --- run page -------------------------------------------------------------------------------

function criteriaRows(verdict) {
  if (!verdict || !verdict.results) return [];
  return verdict.results.map((r) => el("tr", { class: "c-" + r.status },
    el("td", {}, r.name), el("td", {}, r.metric), el("td", {}, fmt(r.value)),
    el("td", {}, `${r.op} ${fmt(r.limit)}`), el("td", {}, r.unit || ""),
    el("td", {}, el("span", { class: "badge c-" + r.status }, r.status.replace("_", " ")))));
}

async function showPlots(run) {
  const box = document.getElementById("plots");
  const plots = run.artifacts.filter((a) => a.name.startsWith("plots/"));
  const latest = Math.max(0, ...plots.map((a) => a.attempt));
  const mine = plots.filter((a) => a.attempt === latest);
  if (!mine.length) { box.replaceChildren(el("p", { class: "muted" }, "no plots (yet)")); return; }
  const items = [];
  for (const a of mine.filter((x) => x.name.endsWith(".png"))) {
    const blob = await (await api(a.url, { raw: true })).blob();
    const svg = mine.find((x) => x.name === a.name.replace(/\.png$/, ".svg"));
    const fig = el("figure", {}, el("img", { src: URL.createObjectURL(blob), alt: a.name, class: "plot" }),
      el("figcaption", {}, a.name, " ", svg ? el("a", { href: "#", "data-url": svg.url, class: "blob" }, "SVG") : null));
    items.push(fig);
  }
  box.replaceChildren(...items);
}

async function runPage(id) {
  const cancel = document.getElementById("r-cancel");
  cancel.addEventListener("click", async () => {
    cancel.disabled = true;
    try { await api(`/runs/${id}/cancel`, { method: "POST" }); } catch (_e) { cancel.disabled = false; }
  });
  document.body.addEventListener("click", (ev) => {
    const a = ev.target.closest("a.blob");
    if (a) { ev.preventDefault(); openBlob(a.dataset.url); }
  });
  const plot = new LivePlot(document.getElementById("live"));
  const render = async () => {
    const r = await api(`/runs/${id}`);
    document.getElementById("r-title").textContent = `${r.scenario_name} · ${r.case}`;
    document.getElementById("r-state").replaceChildren(badge(r.state));
    document.getElementById("r-meta").textContent =
      `${r.backend}/${r.mode} · rig ${r.rig_name || "—"} · attempt ${r.attempt} · seed ${fmt(r.seed)} · started ${when(r.started_at)} · finished ${when(r.finished_at)}`;
    const camp = document.getElementById("r-campaign");
    camp.href = "/ui/campaigns/" + r.campaign_id; camp.textContent = "campaign #" + r.campaign_id;
    cancel.hidden = TERMINAL.has(r.state);
    document.getElementById("r-verdict").replaceChildren(r.verdict ? badge(r.verdict.outcome) : "");
    fill("#criteria", criteriaRows(r.verdict));
    const reasons = (r.reasons || []).map((x) => el("li", {}, typeof x === "string" ? x : JSON.stringify(x)));
    document.getElementById("reasons").replaceChildren(...(reasons.length ? reasons : [el("li", { class: "muted" }, "none")]));
    fill("#metrics", Object.entries(r.metrics || {}).map(([k, v]) => el("tr", {}, el("td", {}, k), el("td", {}, fmt(v)))));
    document.getElementById("artifacts").replaceChildren(...r.artifacts.map((a) =>
      el("li", {}, el("a", { href: "#", class: "blob", "data-url": a.url }, a.name), ` (attempt ${a.attempt}, ${a.size} B)`)));
    await showPlots(r);
    return r;
  };
  const r = await render();
  const status = document.getElementById("live-status");
  if (TERMINAL.has(r.state)) {
    try { plot.setSeries(await api(`/ui/api/runs/${id}/series`)); status.textContent = "stored trace"; }
    catch (_e) { status.textContent = "no trace"; flash(""); }
    return;
  }
  status.textContent = "live";
  await followLive(id, plot, status, async () => { await render(); });
}

// Server-sent events read with fetch (EventSource cannot send the Authorization header).
async function followLive(id, plot, status, onState) {
  const res = await api(`/ui/api/runs/${id}/live`, { raw: true });
  const reader = res.body.getReader();
  const dec = new TextDecoder();
  let buf = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buf += dec.decode(value, { stream: true });
    let cut;
    while ((cut = buf.indexOf("\n\n")) >= 0) {
      const block = buf.slice(0, cut); buf = buf.slice(cut + 2);
      let event = "message"; const data = [];
      for (const line of block.split("\n")) {
        if (line.startsWith("event: ")) event = line.slice(7);
        else if (line.startsWith("data: ")) data.push(line.slice(6));
      }
      if (!data.length) continue;
      const msg = JSON.parse(data.join("\n"));
      if (event === "state") { status.textContent = `live · ${msg.state}`; await onState(msg); }
      else if (event === "samples") { plot.append(msg); status.textContent = "live · telemetry"; }
      else if (event === "series") plot.setSeries(msg);
      else if (event === "end") { status.textContent = `ended · ${msg.state}`; await onState(msg); }
    }
  }
}

class LivePlot {
  constructor(canvas) {
    this.c = canvas; this.t = []; this.theta = []; this.ref = []; this.duty = [];
    this.draw();
  }
  setSeries(s) {
    this.t = s.t.slice(); this.theta = s.theta_deg.slice();
    this.ref = (s.theta_ref_deg || []).slice(); this.duty = s.duty_lean.slice();
    this.draw();
  }
  append(s) {
    this.t.push(...s.t); this.theta.push(...s.theta_deg); this.duty.push(...s.duty_lean);
    const keep = 6000;  // a long run's live view keeps its last samples only
    if (this.t.length > keep) for (const k of ["t", "theta", "duty"]) this[k] = this[k].slice(-keep);
    this.draw();
  }
  draw() {
    const c = this.c, g = c.getContext("2d"), W = c.width, H = c.height;
    const L = 56, R = 56, T = 12, B = 30, w = W - L - R, h = H - T - B;
    g.clearRect(0, 0, W, H);
    g.fillStyle = "#fff"; g.fillRect(0, 0, W, H);
    g.strokeStyle = "#999"; g.lineWidth = 1; g.strokeRect(L, T, w, h);
    g.font = "12px sans-serif"; g.fillStyle = "#333";
    if (!this.t.length) { g.fillText("waiting for data…", L + 10, T + 20); return; }
    const t0 = this.t[0], t1 = Math.max(this.t[this.t.length - 1], t0 + 1e-3);
    let m = 0.5;
    for (const v of this.theta.concat(this.ref)) if (v !== null && Math.abs(v) > m) m = Math.abs(v);
    m *= 1.1;
    const x = (t) => L + ((t - t0) / (t1 - t0)) * w;
    const yl = (v) => T + h / 2 - (v / m) * (h / 2);
    const yr = (v) => T + h / 2 - v * (h / 2);
    g.strokeStyle = "#ddd"; g.beginPath(); g.moveTo(L, yl(0)); g.lineTo(L + w, yl(0)); g.stroke();
    g.fillStyle = "#333";
    g.textAlign = "right";
    for (const v of [-m, -m / 2, 0, m / 2, m]) g.fillText(v.toFixed(2), L - 4, yl(v) + 4);
    g.textAlign = "left";
    for (const v of [-1, 0, 1]) g.fillText(v.toFixed(1), L + w + 4, yr(v) + 4);
    g.textAlign = "center";
    for (let i = 0; i <= 5; i++) { const t = t0 + ((t1 - t0) * i) / 5; g.fillText(t.toFixed(2) + " s", x(t), H - 10); }
    const line = (ys, f, color) => {
      g.strokeStyle = color; g.lineWidth = 1.5; g.beginPath();
      let pen = false;
      for (let i = 0; i < ys.length; i++) {
        if (ys[i] === null) { pen = false; continue; }
        const px = x(this.t[i]), py = f(ys[i]);
        if (pen) g.lineTo(px, py); else { g.moveTo(px, py); pen = true; }
      }
      g.stroke();
    };
    line(this.duty, yr, "#e08a1e");
    if (this.ref.length) line(this.ref, yl, "#888");
    line(this.theta, yl, "#1f5fbf");
  }
}

// --- trends page ----------------------------------------------------------------------------

async function trendsPage() {
  const cat = await api("/ui/api/catalog");
  const opt = (v) => el("option", { value: v }, v);
  document.getElementById("t-scenario").replaceChildren(...cat.scenarios.map(opt));
  document.getElementById("t-controller").replaceChildren(...cat.controllers.map(opt));
  const form = document.getElementById("trend-form");
  form.addEventListener("submit", (ev) => { ev.preventDefault(); showTrend(); });
  await Promise.all([showTrend(), showRegressions()]);
}

async function showTrend() {
  const q = new URLSearchParams({
    metric: document.getElementById("t-metric").value,
    scenario: document.getElementById("t-scenario").value,
    controller: document.getElementById("t-controller").value,
    scheduled_only: document.getElementById("t-scheduled").checked ? "true" : "false",
  });
  const tr = await api("/trends?" + q);
  fill("#trend-points", tr.points.map((p) => el("tr", {},
    el("td", {}, el("a", { href: "/ui/campaigns/" + p.campaign_id }, "#" + p.campaign_id)),
    el("td", {}, fmt(p.schedule_id)), el("td", {}, when(p.created_at)), el("td", {}, fmt(p.value)), el("td", {}, p.n))));
  drawTrend(document.getElementById("trend"), tr);
}

function svgEl(tag, attrs, text) {
  const n = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, String(v));
  if (text !== undefined) n.textContent = text;
  return n;
}

function drawTrend(svg, tr) {
  const W = 960, H = 300, L = 60, R = 20, T = 16, B = 34, w = W - L - R, h = H - T - B;
  const pts = tr.points.filter((p) => p.value !== null);
  const kids = [svgEl("rect", { x: L, y: T, width: w, height: h, class: "frame" })];
  if (!pts.length) {
    kids.push(svgEl("text", { x: L + 10, y: T + 24 }, `no ${tr.metric} history for ${tr.scenario} × ${tr.controller}`));
    svg.replaceChildren(...kids); return;
  }
  let lo = Math.min(...pts.map((p) => p.value)), hi = Math.max(...pts.map((p) => p.value));
  if (hi - lo < 1e-9) { lo -= 0.5 * Math.abs(lo || 1); hi += 0.5 * Math.abs(hi || 1); }
  const x = (i) => L + (pts.length === 1 ? w / 2 : (i / (pts.length - 1)) * w);
  const y = (v) => T + h - ((v - lo) / (hi - lo)) * h;
  kids.push(svgEl("polyline", { points: pts.map((p, i) => `${x(i)},${y(p.value)}`).join(" "), class: "trend" }));
  pts.forEach((p, i) => {
    const dot = svgEl("circle", { cx: x(i), cy: y(p.value), r: 4, class: "dot" });
    dot.append(svgEl("title", {}, `campaign ${p.campaign_id}: ${fmt(p.value)}`));
    kids.push(dot, svgEl("text", { x: x(i), y: H - 12, "text-anchor": "middle" }, "#" + p.campaign_id));
  });
  kids.push(svgEl("text", { x: L - 6, y: y(hi) + 4, "text-anchor": "end" }, fmt(hi)),
    svgEl("text", { x: L - 6, y: y(lo) + 4, "text-anchor": "end" }, fmt(lo)),
    svgEl("text", { x: L + 6, y: T + 14 }, `${tr.metric} · ${tr.scenario} × ${tr.controller}`));
  svg.replaceChildren(...kids);
}

async function showRegressions() {
  const page = await api("/campaigns?limit=200");
  const rows = [];
  for (const c of page.items) {
    for (const x of (c.comparison && c.comparison.regressions) || []) {
      rows.push(el("tr", { class: "regression" },
        el("td", {}, el("a", { href: "/ui/campaigns/" + c.id }, "#" + c.id)), el("td", {}, fmt(c.baseline_id)),
        el("td", {}, x.scenario), el("td", {}, x.controller), el("td", {}, x.metric),
        el("td", {}, fmt(x.baseline)), el("td", {}, fmt(x.current)), el("td", {}, fmt(x.delta)), el("td", {}, fmt(x.tolerance))));
    }
  }
  fill("#regressions", rows);
  const bl = await api("/baselines?limit=200");
  fill("#baselines", bl.items.map((b) => el("tr", {}, el("td", {}, b.id), el("td", {}, b.name),
    el("td", {}, el("a", { href: "/ui/campaigns/" + b.campaign_id }, "#" + b.campaign_id)),
    el("td", {}, Object.keys(b.tolerances).join(", ")), el("td", {}, when(b.created_at)))));
}

// --- boot -------------------------------------------------------------------------------------

document.addEventListener("DOMContentLoaded", () => {
  setupToken();
  const page = document.body.dataset.page;
  if (!token()) {
    // Nothing to ask the API for: every data route needs a token.
    flash("Enter an API token above to see the data (a viewer token reads; an operator token also starts and cancels).");
    return;
  }
  const run = (p) => p.catch((e) => { if (!(e instanceof ApiError)) flash(String(e)); });
  if (page === "overview") {
    wireCancel("#campaigns");
    every(2000, () => refreshRigs(false));
    every(2000, () => refreshCampaigns(10));
    run(setupStartForm());
  } else if (page === "rigs") {
    every(2000, () => refreshRigs(true));
  } else if (page === "campaigns") {
    wireCancel("#campaigns");
    every(3000, () => refreshCampaigns(100));
  } else if (page === "campaign") {
    run(campaignPage(Number(document.body.dataset.campaignId)));
  } else if (page === "run") {
    run(runPage(Number(document.body.dataset.runId)));
  } else if (page === "trends") {
    run(trendsPage());
  }
});
