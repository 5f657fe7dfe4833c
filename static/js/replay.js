// Replay of a finished game with its analysis (GET /api/games/{id}/analysis): both boards
// move by move, the move played and the search's better placement drawn on the bin, the
// grade and loss of every move. The boards are drawn from the placements the server
// recorded; nothing here computes a packing rule.
import { api, drawBoard, escapeHtml, mountTopbar, pct } from "./common.js";
import { svgEl, clearSvg } from "./svgplot.js";

const $ = (id) => document.getElementById(id);
const gameId = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop() || "");
let data = null; // the analysis answer
let ids = [];
let i = 0; // the move shown
let poll = null;

init();

async function init() {
  await mountTopbar();
  $("first").onclick = () => show(0);
  $("prev").onclick = () => show(i - 1);
  $("next").onclick = () => show(i + 1);
  $("last").onclick = () => show(total() - 1);
  document.addEventListener("keydown", (ev) => {
    const keys = { ArrowLeft: i - 1, ArrowRight: i + 1, Home: 0, End: total() - 1 };
    if (ev.key in keys) { ev.preventDefault(); show(keys[ev.key]); }
  });
  await load(true);
}

function total() { return data ? data.game.human.placements.length : 0; }

async function load(first) {
  try {
    data = await api("GET", `/api/games/${encodeURIComponent(gameId)}/analysis`);
  } catch (e) {
    setStatus(e.message, "err");
    return;
  }
  if (first) {
    try {
      const libs = await api("GET", "/api/libraries");
      const lib = libs.find((l) => l.name === data.game.library);
      ids = lib ? lib.ores.map((o) => o.id) : [];
    } catch (e) { ids = []; }
    header();
  }
  summary();
  fillMoves();
  show(Math.min(i, Math.max(0, total() - 1)));
  window.orepackReplay = data; // for scripts and the browser tests (set once drawn)
  if (data.status === "running") {
    const p = data.progress;
    setStatus(`Analysing: ${p.done} of ${p.total} moves` + (p.queued ? ` (${p.queued} analyses before this one)` : "") + "…", "");
    clearTimeout(poll);
    poll = setTimeout(() => load(false), 1000);
  } else if (data.status === "failed") {
    setStatus(`The analysis failed: ${data.error}`, "err");
  } else {
    const s = data.settings;
    setStatus(`Analysed: the agent's top ${s.candidates} placements and yours, each on the same ${s.rollouts} sampled ore futures (playouts by ${s.base}, horizon ${s.horizon}).`, "ok");
  }
}

function header() {
  const g = data.game;
  $("title").textContent = `· ${g.player} vs ${g.policy}`;
  $("setup").textContent = `${g.library} ${g.instance || "all ores"} · ${g.bin} · ${g.mode} · seed ${g.seed}`;
  $("player").textContent = g.player;
  $("pds").textContent = `${pct(g.human_pd)} / ${pct(g.agent_pd)}`;
  $("a-name").textContent = g.policy;
  if (g.study) { $("study-link").hidden = false; $("study-link").href = `/study/${encodeURIComponent(g.study)}`; }
}

function summary() {
  $("accuracy").textContent = data.accuracy == null ? "—" : `${data.accuracy.toFixed(1)} %`;
  if (data.grades) {
    $("grades").innerHTML = Object.entries(data.grades).map(([k, n]) => `<span class="pill g-${k}">${n} ${k}</span>`).join(" ");
  }
  if (data.largest) {
    $("largest").innerHTML = data.largest.length ? data.largest.map((m) =>
      `<a href="#" data-move="${m.move}">move ${m.move + 1}: −${m.loss.toFixed(2)}</a>`).join(", ") : "none";
    for (const a of $("largest").querySelectorAll("a")) a.onclick = (ev) => { ev.preventDefault(); show(+a.dataset.move); };
  }
}

function fillMoves() {
  const tb = document.querySelector("#moves tbody");
  tb.innerHTML = "";
  data.game.human.placements.forEach((p, j) => {
    const m = data.moves[j];
    const tr = document.createElement("tr");
    tr.dataset.move = j;
    tr.innerHTML = `<td>${j + 1}</td><td>${escapeHtml(p.ore)}</td><td class="mono">${p.rotation}·${p.column}</td>` +
      (m ? `<td class="mono">${m.best.rotation}·${m.best.column}</td><td class="num">${m.loss.toFixed(2)}</td><td><span class="pill g-${m.grade}">${m.grade}</span></td>`
         : `<td class="muted">…</td><td></td><td></td>`);
    tr.onclick = () => show(j);
    tb.appendChild(tr);
  });
  lossPlot();
}

function boardAt(side, n) {
  const g = data.game;
  const [L, W] = g.bin.split("x").map(Number);
  const placements = g[side].placements.slice(0, n);
  return { bin_size: [L, W], bin: Array(L).fill("0".repeat(W)), placements };
}

function show(j) {
  const n = total();
  if (!n) { setStatus("This game has no placement of yours to replay.", ""); return; }
  i = Math.max(0, Math.min(n - 1, j));
  const g = data.game, m = data.moves[i], p = g.human.placements[i];
  // your bin after this move (the move outlined), the better placement on the bin before it
  const better = m && (m.best.rotation !== m.human.rotation || m.best.column !== m.human.column);
  drawBoard($("human"), boardAt("human", i + 1), { ids, highlight: p.cells, ghost: better ? { cells: m.best.cells, ok: true } : null, maxW: 420, maxH: 420 });
  const na = Math.min(i + 1, g.agent.placements.length);
  const ap = g.agent.placements[na - 1];
  drawBoard($("agent"), boardAt("agent", na), { ids, highlight: ap ? ap.cells : [], maxW: 420, maxH: 420 });
  $("h-pd").textContent = pct(g.human.pd_history[i + 1] ?? g.human_pd);
  $("a-pd").textContent = pct(g.agent.pd_history[na] ?? g.agent_pd);
  $("pos").textContent = `move ${i + 1} of ${n}`;
  $("h-move").textContent = `${p.ore}: rotation ${p.rotation}, column ${p.column}` + (m ? ` · ${expected()} ${pct(m.human.q)}` : "");
  $("a-move").textContent = ap ? `its move ${na}: ${ap.ore}, rotation ${ap.rotation}, column ${ap.column}` : "no move";
  $("verdict").innerHTML = m ? `<span class="pill g-${m.grade}">${m.grade}</span> loss ${m.loss.toFixed(2)} PD points (± ${m.se.toFixed(2)}) · best: rotation ${m.best.rotation}, column ${m.best.column}, ${expected()} ${pct(m.best.q)}`
    : `<span class="muted">not analysed yet</span>`;
  for (const tr of document.querySelectorAll("#moves tbody tr")) tr.classList.toggle("sel", +tr.dataset.move === i);
  const sel = document.querySelector("#moves tbody tr.sel");
  if (sel && sel.scrollIntoView) sel.scrollIntoView({ block: "nearest" });
}

// q is the mean PD at the playouts' end: the final PD when they run to the episode's end
function expected() {
  const h = data.settings ? data.settings.horizon : "end";
  return h === "end" ? "expected final PD" : `expected PD ${h} placements on`;
}

const GRADE_COLOUR = { best: "#16a34a", good: "#0284c7", inaccuracy: "#d97706", mistake: "#ea580c", blunder: "#dc2626" };

function lossPlot() {
  const svg = $("loss-plot");
  clearSvg(svg);
  const w = svg.clientWidth || 800, h = 160, pad = 28;
  const ms = data.moves, n = Math.max(1, total());
  const top = Math.max(1, ...ms.map((m) => m.loss));
  svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
  svg.appendChild(svgEl("line", { x1: pad, y1: h - pad, x2: w - 4, y2: h - pad, stroke: "#94a3b8" }));
  svg.appendChild(svgEl("text", { x: 2, y: 12, "font-size": 11, fill: "#475569" }, `${top.toFixed(1)}`));
  svg.appendChild(svgEl("text", { x: 2, y: h - pad, "font-size": 11, fill: "#475569" }, "0"));
  const bw = (w - pad - 6) / n;
  ms.forEach((m, j) => {
    const bh = ((h - 2 * pad) * m.loss) / top;
    const r = svgEl("rect", { x: pad + j * bw + 1, y: h - pad - bh, width: Math.max(1, bw - 2), height: Math.max(1, bh), fill: GRADE_COLOUR[m.grade] });
    r.appendChild(svgEl("title", {}, `move ${j + 1}: ${m.loss.toFixed(2)} (${m.grade})`));
    r.style.cursor = "pointer";
    r.addEventListener("click", () => show(j));
    svg.appendChild(r);
  });
  svg.appendChild(svgEl("text", { x: w / 2, y: h - 6, "font-size": 11, fill: "#475569", "text-anchor": "middle" }, "move"));
}

function setStatus(text, kind) {
  const el = $("status");
  el.textContent = text;
  el.className = `status-line ${kind}`;
}
