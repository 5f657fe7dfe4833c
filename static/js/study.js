// A study: create one (/study/new), share its link, take part (one participant per
// browser: the name is asked once), read its results (GET /api/studies/{id}/results): the
// summary the server computes, the rows, and two plots drawn here in SVG. What shows depends
// on who looks (the server says: `mine` for the creator, `me` for this browser's participant):
// the creator sees the seeds, the share and panel links, a practice game, each participant's
// order and completion code, and may delete the study; a participant sees the instructions,
// their next seed or, once every seed is played, their completion code; someone new sees the
// instructions and a name to take part under. The statistics are the server's.
import { api, escapeHtml, mountTopbar, pct } from "./common.js";
import { clearSvg, scale, svgEl } from "./svgplot.js";

const $ = (id) => document.getElementById(id);
const parts = location.pathname.split("/").filter(Boolean); // ["study", ID]
const studyId = decodeURIComponent(parts[1] || "new");
const params = new URLSearchParams(location.search);
let poll = null;

const show = (id, on = true) => $(id).classList.toggle("hidden", !on);
const msg = (id, text, kind = "err") => { $(id).innerHTML = text ? `<div class="msg ${kind}">${escapeHtml(text)}</div>` : ""; };

init();

async function init() {
  await mountTopbar();
  if (studyId === "new") return createForm();
  let s;
  try {
    s = await api("GET", `/api/studies/${encodeURIComponent(studyId)}`);
  } catch (e) {
    msg("view-msg", e.message);
    return;
  }
  window.orepackStudy = s; // for scripts and the browser tests
  const creator = s.seeds != null; // the creator (or the operator, with the token)
  const who = creator ? "creator" : s.me ? "participant" : "new";
  document.body.dataset.viewer = who;
  $("title").textContent = `Study: ${s.name}`;
  headActions(s);
  about(s, creator);
  if (creator) ownerCard(s);
  else if (s.me && s.me.complete) completeCard(s);
  else joinCard(s);
  // the instructions before the first seed (and to the creator, as participants see them)
  const instr = (s.instructions || "").trim();
  if (instr && !(s.me && s.me.complete)) {
    $("instr-text").innerHTML = instr.split(/\n\s*\n/).map((p) => `<p>${escapeHtml(p)}</p>`).join("");
    show("instructions");
  }
  $("csv").href = `/api/studies/${encodeURIComponent(s.id)}/results.csv`;
  loadResults();
}

// controls only for whoever can use them: anyone may start a study; only its creator delete it
function headActions(s) {
  const box = $("head-actions");
  box.innerHTML = `<a class="btn" href="/study/new">New study</a>`;
  if (!s.mine) return;
  const del = document.createElement("button");
  del.className = "btn danger";
  del.id = "delete";
  del.textContent = "Delete study";
  del.onclick = async () => {
    if (!confirm(`Delete the study "${s.name}"? Its games stay on the leaderboard.`)) return;
    try { await api("DELETE", `/api/studies/${encodeURIComponent(s.id)}`); location.href = "/study/new"; }
    catch (e) { msg("view-msg", e.message); }
  };
  box.appendChild(del);
}

function about(s, creator) {
  show("about");
  $("setup").textContent = `${s.library} ${s.instance || "all ores"} · ${s.mode}`;
  $("agent").textContent = s.label;
  // the seeds themselves to the study's creator only (a participant could work out the ores)
  $("seeds").textContent = creator ? `${s.n_seeds}: ${s.seeds.join(", ")}` : `${s.n_seeds}`;
  $("order").textContent = s.counterbalance ? "counterbalanced: each participant starts at another seed" : "the same for everyone";
}

function ownerCard(s) {
  show("owner");
  const link = `${location.origin}/study/${encodeURIComponent(s.id)}`;
  $("share").value = link;
  $("panel-link").textContent = `${link}?participant={PARTICIPANT_ID}`;
  $("copy").onclick = async () => {
    $("share").select();
    try { await navigator.clipboard.writeText($("share").value); } catch (e) { document.execCommand("copy"); }
  };
  $("practice").href = `/play?study=${encodeURIComponent(s.id)}&practice=1`;
  const tb = document.querySelector("#parts tbody");
  tb.innerHTML = s.participants.length ? s.participants.map((p) => `<tr><td>${escapeHtml(p.player)}</td>
    <td class="num">${p.done} of ${s.n_seeds}</td><td class="num">${p.lost}</td>
    <td class="mono">${p.order.map((i) => i + 1).join(" → ")}</td>
    <td class="mono">${p.code ? escapeHtml(p.code) : `<span class="muted">not complete</span>`}</td></tr>`).join("")
    : `<tr><td colspan="5" class="muted">No participant yet: share the link.</td></tr>`;
}

function completeCard(s) {
  const m = s.me;
  show("complete");
  $("code").textContent = m.code;
  $("complete-text").textContent = `${m.player}, you have played every seed of this study (${m.done} of ${m.total}` +
    (m.lost ? `; ${m.lost} game${m.lost > 1 ? "s were" : " was"} lost unfinished by the lab and not dealt again` : "") + ").";
}

function joinCard(s) {
  show("join");
  const m = s.me;
  const fromPanel = (params.get("participant") || "").trim();
  const name = $("player");
  if (m) { // this browser takes part already: under that name only
    name.value = m.player;
    name.readOnly = true;
    $("join-title").textContent = `You take part as ${m.player}`;
    $("join-note").textContent = "One participant per browser: your games continue under this name." +
      (fromPanel && fromPanel !== m.player ? ` (The id in this link, ${fromPanel}, is not used.)` : "");
  } else if (fromPanel) {
    name.value = fromPanel;
    name.readOnly = true;
    $("join-note").textContent = "Your name is the participant id your link carries.";
  } else {
    name.value = localStorage.getItem("orepack.player") || "";
    $("join-note").textContent = "The name you choose is yours in this study: this browser plays under it only.";
  }
  const played = m ? m.done + m.lost : 0;
  $("play").textContent = played ? `Play your next seed (${played + 1} of ${s.n_seeds})` : "Play your first seed";
  $("me").textContent = m ? `${m.done} of ${s.n_seeds} seeds played` : `${s.n_seeds} seeds, one game each`;
  const sync = () => {
    $("play").href = `/play?study=${encodeURIComponent(s.id)}&player=${encodeURIComponent(name.value.trim())}`;
  };
  name.oninput = sync;
  $("play").onclick = (ev) => {
    if (!name.value.trim()) { ev.preventDefault(); msg("view-msg", "Enter your name first."); return; }
    localStorage.setItem("orepack.player", name.value.trim());
  };
  sync();
}

// ------------------------------------------------------------------ create
async function createForm() {
  show("create");
  $("title").textContent = "New study";
  $("sub").textContent = "Fix a setup, its seeds and the agent; share the link. Each participant plays every seed once.";
  let libs = [], pols = [], info = null;
  try {
    [libs, pols, info] = await Promise.all([api("GET", "/api/libraries"), api("GET", "/api/policies"), api("GET", "/api/lab")]);
  } catch (e) {
    msg("create-msg", e.message);
    return;
  }
  for (const l of libs) $("c-library").insertAdjacentHTML("beforeend", `<option>${escapeHtml(l.name)}</option>`);
  const fillInstances = (want) => {
    const lib = libs.find((l) => l.name === $("c-library").value);
    $("c-instance").innerHTML = (lib ? lib.instances.map((i) => `<option>${escapeHtml(i.id)}</option>`).join("") : "") + `<option value="">all ores</option>`;
    if (want && [...$("c-instance").options].some((o) => o.value === want)) $("c-instance").value = want;
  };
  const fillPolicies = () => {
    const mode = $("c-mode").value;
    $("c-policy").innerHTML = pols.filter((p) => p.available && p.modes.includes(mode))
      .map((p) => `<option>${escapeHtml(p.name)}</option>`).join("");
    $("c-policy").value = info.default_policy[mode];
    syncSearch();
  };
  let searchForced = false; // "auto" comes back with the agent
  const syncSearch = () => {
    const agent = $("c-policy").value === "agent";
    $("c-search").disabled = !agent;
    if (!agent) { if ($("c-search").value !== "0") searchForced = true; $("c-search").value = "0"; }
    else if (searchForced) { $("c-search").value = ""; searchForced = false; }
  };
  // the same defaults as /play: library1, instance S-5-1
  if (libs.some((l) => l.name === "library1")) $("c-library").value = "library1";
  $("c-library").onchange = () => fillInstances();
  $("c-mode").onchange = fillPolicies;
  $("c-policy").onchange = syncSearch;
  fillInstances("S-5-1");
  fillPolicies();
  $("c-go").onclick = async () => {
    const seeds = $("c-seeds").value.split(/[\s,;]+/).filter(Boolean).map(Number);
    const body = {
      name: $("c-name").value.trim() || "study",
      library: $("c-library").value,
      instance: $("c-instance").value || null,
      mode: $("c-mode").value,
      policy: $("c-policy").value || null,
      search: $("c-search").value === "" ? null : parseInt($("c-search").value, 10),
      seeds,
      instructions: $("c-instructions").value,
      counterbalance: $("c-counter").checked,
    };
    try {
      const s = await api("POST", "/api/studies", body);
      location.href = s.url;
    } catch (e) {
      msg("create-msg", e.message);
    }
  };
  try { // this browser's studies, to come back to
    const mine = await api("GET", "/api/studies");
    if (mine.length) {
      show("mine");
      $("mine-rows").innerHTML = mine.map((s) => `<tr><td><a href="/study/${encodeURIComponent(s.id)}">${escapeHtml(s.name)}</a></td>
        <td>${escapeHtml(s.library)} ${escapeHtml(s.instance || "all ores")} · ${s.mode} · ${escapeHtml(s.label)}</td><td class="num">${s.n_seeds}</td></tr>`).join("");
    }
  } catch (e) { /* the form works without the list */ }
}

// ------------------------------------------------------------------ results
async function loadResults() {
  let r;
  try {
    r = await api("GET", `/api/studies/${encodeURIComponent(studyId)}/results`);
  } catch (e) {
    msg("view-msg", e.message);
    return;
  }
  show("results");
  show("plots", r.rows.length > 0); // no empty plot cards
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
  tb.innerHTML = rows.length ? "" : `<tr><td colspan="11" class="muted">No finished games yet.</td></tr>`;
  for (const r of rows) {
    tb.insertAdjacentHTML("beforeend", `<tr><td>${escapeHtml(r.player)}</td><td class="num">${r.seed_index + 1}</td><td class="num">${r.seed ?? "–"}</td><td class="num">${r.position + 1}</td>
      <td class="num">${pct(r.human_pd)}</td><td class="num">${pct(r.agent_pd)}</td><td class="num">${pp(r.difference)}</td>
      <td class="num">${r.moves}</td><td class="num">${r.seconds_per_move == null ? "—" : r.seconds_per_move.toFixed(1)}</td>
      <td class="num">${r.accuracy == null ? "…" : r.accuracy.toFixed(1)}</td>
      <td>${r.open ? `<a href="/replay/${encodeURIComponent(r.game)}">replay</a>` : `<span class="small muted" title="a seed's games open once you have played it">after you play it</span>`}</td></tr>`);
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
