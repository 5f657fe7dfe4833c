// Replay of a finished game with its analysis (GET /api/games/{id}/analysis): both boards
// move by move, the move played and the search's better placement drawn on the bin, the
// grade and loss of every move; at a mistake or a blunder, "Retry this move": the same board
// and ore (GET .../analysis/moves/{i}), another placement graded by the search (POST
// .../retry). The boards are drawn from the placements and landing rows the server sends;
// nothing here computes a packing rule.
import { api, colorOf, drawBoard, drawOre, escapeHtml, mountTopbar, pct } from "./common.js";
import { svgEl, clearSvg } from "./svgplot.js";

const $ = (id) => document.getElementById(id);
const gameId = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop() || "");
let data = null; // the analysis answer
let ids = [];
let i = 0; // the move shown
let poll = null;
let retry = null; // while retrying move i: {state, k, y, result}
const RETRY_GRADES = new Set(["mistake", "blunder"]);

init();

async function init() {
  await mountTopbar();
  $("first").onclick = () => show(0);
  $("prev").onclick = () => show(i - 1);
  $("next").onclick = () => show(i + 1);
  $("last").onclick = () => show(total() - 1);
  document.addEventListener("keydown", (ev) => {
    if (retry) return retryKey(ev);
    const keys = { ArrowLeft: i - 1, ArrowRight: i + 1, Home: 0, End: total() - 1 };
    if (ev.key in keys) { ev.preventDefault(); show(keys[ev.key]); }
  });
  $("retry").onclick = startRetry;
  $("r-left").onclick = () => retryMove(-1);
  $("r-right").onclick = () => retryMove(1);
  $("r-ccw").onclick = () => retryRotate(1);
  $("r-cw").onclick = () => retryRotate(-1);
  $("r-grade").onclick = gradeRetry;
  $("r-cancel").onclick = endRetry;
  const hc = $("human");
  hc.addEventListener("mousemove", (ev) => { if (retry && !retry.result) pointAt(ev); });
  // a click or a tap previews where the ore lands; the grade button commits
  hc.addEventListener("click", (ev) => { if (retry) { retry.result = null; pointAt(ev); } });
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
  if (g.study) { // a study's game links to its study; an ordinary game has no such button
    const a = document.createElement("a");
    a.className = "btn";
    a.id = "study-link";
    a.href = `/study/${encodeURIComponent(g.study)}`;
    a.textContent = "Study";
    $("head-actions").prepend(a);
  }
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
  if (retry) endRetry(false);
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
  // offered where it teaches something: at a mistake or a blunder
  $("retry").classList.toggle("hidden", !(m && RETRY_GRADES.has(m.grade)));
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

// ---------------------------------------------------------------- retry this move
const BOARD_MAX = 420;

async function startRetry() {
  const j = i;
  $("retry").disabled = true;
  try {
    const st = await api("GET", `/api/games/${encodeURIComponent(gameId)}/analysis/moves/${j}`);
    if (j !== i) return;
    const W = st.bin_size[1];
    retry = { state: st, k: st.played.rotation, y: st.played.column, result: null };
    retry.y = Math.max(0, Math.min(W - 1, retry.y));
    $("retry-card").classList.remove("hidden");
    $("retry-title").textContent = `Retry move ${j + 1}: ${st.ore.id}`;
    $("retry-result").textContent = "";
    $("retry-result").className = "status-line";
    $("human").classList.add("retrying");
    drawRetry();
    $("human").scrollIntoView({ block: "nearest" });
  } catch (e) {
    setStatus(e.message, "err");
  } finally {
    $("retry").disabled = false;
  }
}

function endRetry(redraw = true) {
  retry = null;
  $("retry-card").classList.add("hidden");
  $("human").classList.remove("retrying");
  window.orepackRetry = null;
  if (redraw) show(i);
}

// where the ore of the retried move lands in rotation k, column y: the server's landing row
// and mask (the rotation a move is played as: canonical[k])
function retryPreview() {
  const st = retry.state, W = st.bin_size[1];
  const rows = st.ore.rotations[retry.k];
  const h = rows.length, w = rows[0].length;
  retry.y = Math.max(0, Math.min(W - w, retry.y));
  const kk = st.ore.canonical[retry.k];
  const ok = st.mask[kk * W + retry.y];
  const x = ok ? st.landing[kk][retry.y] : 0;
  const cells = [];
  for (let a = 0; a < h; a++) for (let b = 0; b < w; b++) if (rows[a][b] === "1") cells.push([x + a, retry.y + b]);
  return { cells, ok };
}

function drawRetry() {
  const st = retry.state;
  const board = { bin_size: st.bin_size, bin: st.bin, placements: st.placements };
  const r = retry.result;
  if (r) { // the placement graded, outlined; the search's best, when it differs, as the ghost
    const differs = r.best.rotation !== r.retry.rotation || r.best.column !== r.retry.column;
    drawBoard($("human"), { ...board, placements: st.placements.concat([{ ore: st.ore.id, cells: r.retry.cells }]) },
      { ids, highlight: r.retry.cells, ghost: differs ? { cells: r.best.cells, ok: true } : null, maxW: BOARD_MAX, maxH: BOARD_MAX });
  } else {
    drawBoard($("human"), board, { ids, ghost: retryPreview(), maxW: BOARD_MAX, maxH: BOARD_MAX });
  }
  const pv = retryPreview();
  drawOre($("retry-ore"), st.ore.rotations[retry.k], colorOf(st.ore.id, ids), 72, 12);
  $("r-where").textContent = `rotation ${retry.k}, column ${retry.y}` + (pv.ok ? "" : " · does not fit here");
  $("h-pd").textContent = pct(st.pd);
  $("h-move").textContent = r ? `your retry: rotation ${r.retry.rotation}, column ${r.retry.column} · ${expected()} ${pct(r.retry.q)}`
    : `before move ${st.move + 1}: ${st.ore.id} to place (in the game: rotation ${st.played.rotation}, column ${st.played.column})`;
  $("r-grade").disabled = !pv.ok || !!retry.busy;
  window.orepackRetry = { move: st.move, k: retry.k, y: retry.y, ok: pv.ok, result: r }; // for the browser tests
}

function pointAt(ev) {
  const st = retry.state, W = st.bin_size[1];
  const box = $("human").getBoundingClientRect();
  const col = Math.floor(((ev.clientX - box.left) / box.width) * W);
  const w = st.ore.rotations[retry.k][0].length;
  retry.y = col - Math.floor((w - 1) / 2); // the pointer at the ore's middle
  drawRetry();
}

function retryMove(d) { retry.result = null; retry.y += d; drawRetry(); }
function retryRotate(d) { retry.result = null; retry.k = (retry.k + d + 4) % 4; drawRetry(); }

function retryKey(ev) {
  const k = ev.key;
  if (k === "ArrowLeft" || k === "ArrowRight") { ev.preventDefault(); retryMove(k === "ArrowLeft" ? -1 : 1); }
  else if (k === "ArrowUp" || k === "q" || k === "Q") { ev.preventDefault(); retryRotate(1); }
  else if (k === "e" || k === "E") { ev.preventDefault(); retryRotate(-1); }
  else if (k === "Enter") { ev.preventDefault(); gradeRetry(); }
  else if (k === "Escape") { ev.preventDefault(); endRetry(); }
}

async function gradeRetry() {
  if (!retry || retry.busy || !retryPreview().ok) return;
  const st = retry.state;
  retry.busy = true;
  $("r-grade").disabled = true;
  $("retry-result").textContent = "Grading by the search…";
  $("retry-result").className = "status-line";
  try {
    const r = await api("POST", `/api/games/${encodeURIComponent(gameId)}/analysis/moves/${st.move}/retry`,
      { rotation: retry.k, column: retry.y });
    if (!retry || retry.state !== st) return;
    retry.result = r;
    const better = r.gain > 0 ? `${r.gain.toFixed(2)} PD points better than` : r.gain < 0 ? `${(-r.gain).toFixed(2)} PD points worse than` : "as good as";
    $("retry-result").innerHTML = `<span class="pill g-${r.grade}">${r.grade}</span> loss ${r.loss.toFixed(2)} PD points (± ${r.se.toFixed(2)}), ${expected()} ${pct(r.retry.q)}: ${better} your move in the game (<span class="pill g-${r.played.grade}">${r.played.grade}</span> ${r.played.loss.toFixed(2)}).` +
      (r.loss > 0 ? ` The search's best (teal): rotation ${r.best.rotation}, column ${r.best.column}.` : " The search finds nothing better.");
    $("retry-result").className = "status-line ok";
  } catch (e) {
    $("retry-result").textContent = e.message;
    $("retry-result").className = "status-line err";
  } finally {
    if (retry) { retry.busy = false; drawRetry(); }
  }
}
