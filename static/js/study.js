// A study: create one (/study/new), share its link, play its next seed (on /play), read its
// results (GET /api/studies/{id}/results): the summary the server computes, the rows, and
// two plots drawn here in SVG. The statistics are the server's; this page only shows them.
import { api, escapeHtml, mountTopbar, pct } from "./common.js";
import { clearSvg, scale, svgEl } from "./svgplot.js";

const $ = (id) => document.getElementById(id);
const studyId = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop() || "new");
let poll = null;

init();

async function init() {
  await mountTopbar();
  if (studyId === "new") return createForm();
  let s;
  try {
    s = await api("GET", `/api/studies/${encodeURIComponent(studyId)}`);
  } catch (e) {
    $("sub").innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`;
    return;
  }
  window.orepackStudy = s; // for scripts and the browser tests
  $("view").hidden = false;
  $("title").textContent = `Study: ${s.name}`;
  $("setup").textContent = `${s.library} ${s.instance || "all ores"} · ${s.mode}`;
  $("agent").textContent = s.label;
  // the seeds themselves to the study's creator only (a participant could work out the ores)
  $("seeds").textContent = s.seeds ? `${s.n_seeds}: ${s.seeds.join(", ")}` : `${s.n_seeds} (shown to the study's creator)`;
  $("share").value = `${location.origin}/study/${encodeURIComponent(s.id)}`;
  $("copy").onclick = async () => {
    $("share").select();
    try { await navigator.clipboard.writeText($("share").value); } catch (e) { document.execCommand("copy"); }
  };
  $("player").value = localStorage.getItem("orepack.player") || "";
  const syncPlay = () => {
    const name = $("player").value.trim();
    $("play").href = `/play?study=${encodeURIComponent(s.id)}&player=${encodeURIComponent(name)}`;
    const p = (s.participants || []).find((x) => x.player === name);
    $("me").textContent = name ? `${p ? p.done : 0} of ${s.n_seeds} seeds played` : "";
  };
  $("player").oninput = syncPlay;
  $("play").onclick = (ev) => {
    if (!$("player").value.trim()) { ev.preventDefault(); $("view-msg").innerHTML = `<div class="msg err">Enter your name first.</div>`; return; }
    localStorage.setItem("orepack.player", $("player").value.trim());
  };
  syncPlay();
  if (s.mine) {
    $("delete").hidden = false;
    $("delete").onclick = async () => {
      if (!confirm(`Delete the study "${s.name}"? Its games stay on the leaderboard.`)) return;
      try { await api("DELETE", `/api/studies/${encodeURIComponent(s.id)}`); location.href = "/study/new"; }
      catch (e) { $("view-msg").innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`; }
    };
  }
  $("csv").href = `/api/studies/${encodeURIComponent(s.id)}/results.csv`;
  loadResults();
}

// ------------------------------------------------------------------ create
async function createForm() {
  $("create").hidden = false;
  $("title").textContent = "New study";
  let libs = [], pols = [], info = null;
  try {
    [libs, pols, info] = await Promise.all([api("GET", "/api/libraries"), api("GET", "/api/policies"), api("GET", "/api/lab")]);
  } catch (e) {
    $("create-msg").innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`;
    return;
  }
  for (const l of libs) $("c-library").insertAdjacentHTML("beforeend", `<option>${escapeHtml(l.name)}</option>`);
  const fillInstances = () => {
    const lib = libs.find((l) => l.name === $("c-library").value);
    $("c-instance").innerHTML = (lib ? lib.instances.map((i) => `<option>${escapeHtml(i.id)}</option>`).join("") : "") + `<option value="">all ores</option>`;
  };
  const fillPolicies = () => {
    const mode = $("c-mode").value;
    $("c-policy").innerHTML = pols.filter((p) => p.available && p.modes.includes(mode))
      .map((p) => `<option>${escapeHtml(p.name)}</option>`).join("");
    $("c-policy").value = info.default_policy[mode];
    syncSearch();
  };
  const syncSearch = () => {
    const agent = $("c-policy").value === "agent";
    $("c-search").disabled = !agent;
    if (!agent) $("c-search").value = "0";
  };
  $("c-library").onchange = fillInstances;
  $("c-mode").onchange = fillPolicies;
  $("c-policy").onchange = syncSearch;
  fillInstances();
  fillPolicies();
  $("c-go").onclick = async () => {
    const seeds = $("c-seeds").value.split(/[\s,;]+/).filter(Boolean).map(Number);
    const body = {
      name: $("c-name").value.trim() || "study",
      library: $("c-library").value,
      instance: $("c-instance").value || null,
      mode: $("c-mode").value,
      policy: $("c-policy").value || null,
      search: parseInt($("c-search").value, 10) || 0,
      seeds,
    };
    try {
      const s = await api("POST", "/api/studies", body);
      location.href = s.url;
    } catch (e) {
      $("create-msg").innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`;
    }
  };
}

// ------------------------------------------------------------------ results
async function loadResults() {
  let r;
  try {
    r = await api("GET", `/api/studies/${encodeURIComponent(studyId)}/results`);
  } catch (e) {
    $("view-msg").innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`;
    return;
  }
  $("results").hidden = false;
  $("plots").hidden = !r.rows.length;
  summaryTable(r.summary);
  rowsTable(r.rows);
  if (r.rows.length) { pdPlot(r.curves); seedPlot(r.per_seed); }
  $("pending").textContent = r.analysis_pending ? `analysing ${r.analysis_pending} game(s)…` : "";
  window.orepackResults = r; // for scripts and the browser tests (set once drawn)
  clearTimeout(poll);
  if (r.analysis_pending) poll = setTimeout(loadResults, 3000);
}

const pp = (v) => (v == null ? "—" : `${v >= 0 ? "+" : ""}${(100 * v).toFixed(2)}`);

function summaryTable(sm) {
  const tb = document.querySelector("#summary tbody");
  const line = (who, s) => `<tr><td>${who}</td><td class="num">${s.n}</td>` +
    (s.n ? `<td class="num">${pct(s.human_mean)}</td><td class="num">${pct(s.agent_mean)}</td><td class="num">${pp(s.difference_mean)}</td>
    <td class="num">${s.ci95 ? `${pp(s.ci95[0])} … ${pp(s.ci95[1])}` : "—"}</td><td class="num">${(100 * s.human_win_share).toFixed(0)} %</td>
    <td class="num">${s.accuracy_mean == null ? "—" : s.accuracy_mean.toFixed(1)}</td>` : `<td colspan="6" class="muted">no finished game yet</td>`) + "</tr>";
  tb.innerHTML = line("<b>all participants</b>", sm.pooled) + sm.participants.map((p) => line(escapeHtml(p.player), p)).join("");
}

function rowsTable(rows) {
  const tb = document.querySelector("#rows tbody");
  tb.innerHTML = rows.length ? "" : `<tr><td colspan="10" class="muted">No finished games yet.</td></tr>`;
  for (const r of rows) {
    tb.insertAdjacentHTML("beforeend", `<tr><td>${escapeHtml(r.player)}</td><td class="num">${r.seed_index + 1}</td><td class="num">${r.seed ?? "–"}</td>
      <td class="num">${pct(r.human_pd)}</td><td class="num">${pct(r.agent_pd)}</td><td class="num">${pp(r.difference)}</td>
      <td class="num">${r.moves}</td><td class="num">${r.seconds_per_move == null ? "—" : r.seconds_per_move.toFixed(1)}</td>
      <td class="num">${r.accuracy == null ? "…" : r.accuracy.toFixed(1)}</td><td><a href="/replay/${encodeURIComponent(r.game)}">replay</a></td></tr>`);
  }
}

function axes(svg, w, h, pad, x, y, xTicks, yTicks, yFmt) {
  svg.appendChild(svgEl("line", { x1: pad.l, y1: h - pad.b, x2: w - pad.r, y2: h - pad.b, stroke: "#94a3b8" }));
  svg.appendChild(svgEl("line", { x1: pad.l, y1: pad.t, x2: pad.l, y2: h - pad.b, stroke: "#94a3b8" }));
  for (const t of yTicks) {
    svg.appendChild(svgEl("line", { x1: pad.l, y1: y(t), x2: w - pad.r, y2: y(t), stroke: "#e2e8f0" }));
    svg.appendChild(svgEl("text", { x: pad.l - 4, y: y(t) + 4, "font-size": 11, fill: "#475569", "text-anchor": "end" }, yFmt(t)));
  }
  for (const [t, label] of xTicks) {
    svg.appendChild(svgEl("text", { x: x(t), y: h - pad.b + 14, "font-size": 11, fill: "#475569", "text-anchor": "middle" }, label));
  }
}

function pdPlot(c) {
  const svg = $("pd-plot");
  clearSvg(svg);
  const w = svg.clientWidth || 560, h = 260, pad = { l: 44, r: 10, t: 10, b: 30 };
  svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
  const n = c.moves.length;
  const x = scale(0, Math.max(1, n - 1), pad.l, w - pad.r), y = scale(0, 1, h - pad.b, pad.t);
  const step = Math.max(1, Math.ceil(n / 8));
  axes(svg, w, h, pad, x, y, c.moves.filter((m) => m % step === 0).map((m) => [m, String(m)]), [0, 0.25, 0.5, 0.75, 1], (t) => `${Math.round(100 * t)}%`);
  const band = c.moves.map((m) => `${x(m)},${y(c.human_hi[m])}`).concat(c.moves.slice().reverse().map((m) => `${x(m)},${y(c.human_lo[m])}`));
  svg.appendChild(svgEl("polygon", { points: band.join(" "), fill: "rgba(13,148,136,0.22)", stroke: "none" }));
  const line = (vals, attrs) => svg.appendChild(svgEl("polyline", { points: c.moves.map((m) => `${x(m)},${y(vals[m])}`).join(" "), fill: "none", ...attrs }));
  line(c.human_median, { stroke: "#0d9488", "stroke-width": 3 });
  line(c.agent, { stroke: "#4338ca", "stroke-width": 2, "stroke-dasharray": "7 5" });
  svg.appendChild(svgEl("text", { x: pad.l + 8, y: pad.t + 14, "font-size": 12, fill: "#0d9488" }, "humans: median, 25–75 %"));
  svg.appendChild(svgEl("text", { x: pad.l + 8, y: pad.t + 30, "font-size": 12, fill: "#4338ca" }, "agent (dashed)"));
  svg.appendChild(svgEl("text", { x: (pad.l + w) / 2, y: h - 2, "font-size": 11, fill: "#475569", "text-anchor": "middle" }, "move"));
}

function seedPlot(seeds) {
  const svg = $("seed-plot");
  clearSvg(svg);
  const w = svg.clientWidth || 560, h = 260, pad = { l: 44, r: 10, t: 10, b: 30 };
  svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
  const all = seeds.flatMap((s) => s.differences).map((d) => 100 * d);
  const m = 1.15 * Math.max(1, ...all.map(Math.abs));
  const n = seeds.length;
  const x = scale(-0.5, n - 0.5, pad.l, w - pad.r), y = scale(-m, m, h - pad.b, pad.t);
  const ticks = [-m, -m / 2, 0, m / 2, m];
  axes(svg, w, h, pad, x, y, seeds.map((s, i) => [i, s.seed == null ? `#${i + 1}` : `#${i + 1} (${s.seed})`]), ticks, (t) => t.toFixed(1));
  svg.appendChild(svgEl("line", { x1: pad.l, y1: y(0), x2: w - pad.r, y2: y(0), stroke: "#334155" }));
  const bw = Math.min(40, (w - pad.l - pad.r) / n / 2);
  seeds.forEach((s, i) => {
    if (s.mean != null) {
      const v = 100 * s.mean;
      svg.appendChild(svgEl("rect", { x: x(i) - bw / 2, y: Math.min(y(v), y(0)), width: bw, height: Math.abs(y(v) - y(0)), fill: v >= 0 ? "rgba(22,163,74,0.35)" : "rgba(220,38,38,0.30)" }));
    }
    s.differences.forEach((d, k) => {
      const dot = svgEl("circle", { cx: x(i) + (k - (s.differences.length - 1) / 2) * 4, cy: y(100 * d), r: 4, fill: "#0f172a" });
      dot.appendChild(svgEl("title", {}, `${(100 * d).toFixed(2)} PD points`));
      svg.appendChild(dot);
    });
  });
}
