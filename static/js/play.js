// Human versus agent: both boards get the same ore stream (same seed). The preview of where
// the ore lands comes from the state's no-fit matrix and mask; the server refuses a masked
// move (409) and the board stays as it was. A mouse previews by pointing and drops with a
// click; a finger's first tap previews and a second tap on the same placement drops. On a
// phone the board is sized so that it and the ore's card under it fit one screen.
import { api, colorOf, drawBoard, drawOre, escapeHtml, mountTopbar, pct, toast } from "./common.js";

const $ = (id) => document.getElementById(id);
const HINT = 8; // pixels above the bin: which columns are allowed for the current rotation

let libraries = [];
let game = null;
let k = 0; // rotation shown
let y = 0; // column of the ore's left edge
let busy = false;
let chart = null;
let ids = [];
let study = null; // ?study=ID: the games are that study's seeds, in order (routers/studies.py)
let armed = null; // touch: the placement ({k, y}) a first tap previewed; a second tap there drops
let pointer = "mouse"; // the kind of pointer that pressed the board last
let chrome = null; // one column: the height of everything but the board in the two cards
const phone = window.matchMedia("(max-width: 640px)"); // lab.css's phone layout

init();

async function init() {
  await mountTopbar();
  const params = new URLSearchParams(location.search);
  $("player").value = localStorage.getItem("orepack.player") || "";
  $("seed").value = params.get("seed") || randomSeed();
  if (params.get("study")) await setupStudy(params.get("study"), params.get("player"), params.get("practice") === "1");
  try {
    const [libs, pols, info] = await Promise.all([
      api("GET", "/api/libraries"), api("GET", "/api/policies"), api("GET", "/api/lab"),
    ]);
    libraries = libs;
    fillLibraries(params.get("library") || "library1");
    fillInstances(params.get("instance"));
    fillPolicies(pols, info.default_policy);
    if (params.get("mode")) $("mode").value = params.get("mode");
  } catch (e) {
    $("setup-msg").innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`;
  }
  $("library").onchange = () => fillInstances();
  $("mode").onchange = () => fillPolicies(null);
  $("policy").onchange = syncSearch;
  $("dice").onclick = (ev) => { ev.preventDefault(); $("seed").value = randomSeed(); };
  $("start").onclick = start;
  $("drop").onclick = drop;
  $("rot-ccw").onclick = () => rotate(1);
  $("rot-cw").onclick = () => rotate(-1);
  const hc = $("human");
  hc.addEventListener("mousemove", onMouse);
  hc.addEventListener("pointerdown", (ev) => { pointer = ev.pointerType || "mouse"; });
  hc.addEventListener("click", onBoardClick);
  hc.addEventListener("wheel", (ev) => { ev.preventDefault(); rotate(ev.deltaY > 0 ? -1 : 1); }, { passive: false });
  hc.addEventListener("contextmenu", (ev) => { ev.preventDefault(); rotate(1); });
  document.addEventListener("keydown", onKey);
  window.addEventListener("resize", () => { chrome = null; if (game) render(); else drawEmpty(); });
  loadTop();
  drawEmpty();
}

function randomSeed() { return Math.floor(Math.random() * 1e6); }

let policiesCache = null;
let defaults = { op1s: "agent", op2s: "agent" };
function fillPolicies(pols, defs) {
  if (pols) policiesCache = pols;
  if (defs) defaults = defs;
  const mode = $("mode").value;
  const sel = $("policy");
  const keep = sel.value;
  sel.innerHTML = "";
  for (const p of policiesCache || []) {
    if (!p.available || !p.modes.includes(mode)) continue;
    const o = document.createElement("option");
    o.value = p.name;
    o.textContent = p.kind === "checkpoint" ? `${p.name} (checkpoint)` : p.name;
    sel.appendChild(o);
  }
  const want = [...sel.options].some((o) => o.value === keep) ? keep : defaults[mode];
  if (want) sel.value = want;
  syncSearch();
}

// search is the agent's own (the API refuses it for the other policies); "auto" (empty: the
// lab's default, the agent's search where it fits the decision budget) comes back with the agent
let searchForced = false;
function syncSearch() {
  const agent = $("policy").value === "agent";
  $("search").disabled = !agent;
  if (!agent) { if ($("search").value !== "0") searchForced = true; $("search").value = "0"; }
  else if (searchForced) { $("search").value = ""; searchForced = false; }
}

function fillLibraries(want) {
  const sel = $("library");
  sel.innerHTML = "";
  for (const l of libraries) {
    const o = document.createElement("option");
    o.value = l.name;
    o.textContent = l.source === "user" ? `${l.name} (your ores)` : l.name;
    sel.appendChild(o);
  }
  sel.value = libraries.some((l) => l.name === want) ? want : "library1";
}

function fillInstances(want) {
  const lib = libraries.find((l) => l.name === $("library").value);
  const sel = $("instance");
  sel.innerHTML = "";
  for (const i of lib ? lib.instances : []) {
    const o = document.createElement("option");
    o.value = i.id;
    o.textContent = `${i.id} (${i.ores.length} ores, ${i.bin[0]}×${i.bin[1]})`;
    sel.appendChild(o);
  }
  const all = document.createElement("option");
  all.value = "";
  all.textContent = lib ? `all ${lib.ores.length} ores (${lib.default_bin[0]}×${lib.default_bin[1]})` : "all ores";
  sel.appendChild(all);
  if (want !== undefined && want !== null && [...sel.options].some((o) => o.value === want)) sel.value = want;
}

// a study sets the game: only the player's name is asked for
// (practice: the creator's practice game on the study's setup, not counted)
async function setupStudy(id, player, practice) {
  if (player) $("player").value = player;
  for (const f of ["library", "instance", "mode", "policy", "search", "seed"]) $(f).closest("label").classList.add("hidden");
  $("start").textContent = practice ? "Start a practice game" : "Play your next seed";
  try {
    const s = await api("GET", `/api/studies/${encodeURIComponent(id)}`);
    study = { id: s.id, name: s.name, seeds: s.n_seeds, practice };
    if (s.me && !practice) { $("player").value = s.me.player; $("player").readOnly = true; } // one participant per browser
    const order = s.counterbalance ? "in your order" : "in a fixed order";
    const link = `<a href="/study/${encodeURIComponent(s.id)}">${escapeHtml(s.name)}</a>`;
    $("setup-msg").innerHTML = `<div class="msg info">${practice ? "Practice game (not counted) of study" : "Study"} ${link}: ${s.n_seeds} seeds ${order} against ${escapeHtml(s.label)} (${escapeHtml(s.library)} ${escapeHtml(s.instance || "all ores")}, ${s.mode}).</div>`;
    // no start button for who cannot start: the creator (practice only) or a participant done
    const why = practice ? null : s.seeds != null ? `You created ${link}: you know its seeds, so your games are not counted; open a practice game from its page.`
      : s.me && s.me.complete ? `You have played every seed of ${link}: its page has your completion code.` : null;
    if (why) { $("start").classList.add("hidden"); $("setup-msg").insertAdjacentHTML("beforeend", `<div class="msg ok">${why}</div>`); }
  } catch (e) {
    $("setup-msg").innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`;
  }
}

async function start() {
  const player = $("player").value.trim() || "anonymous";
  localStorage.setItem("orepack.player", player);
  const seed = parseInt($("seed").value, 10);
  const body = study ? { player, study: study.id, ...(study.practice ? { practice: true } : {}) } : {
    player,
    library: $("library").value,
    instance: $("instance").value || null,
    mode: $("mode").value,
    policy: $("policy").value || null,
    search: $("search").value === "" ? null : parseInt($("search").value, 10),
    seed: Number.isFinite(seed) && seed >= 0 ? seed : randomSeed(),
  };
  $("start").disabled = true;
  if (!study) $("setup-msg").innerHTML = "";
  try {
    game = await api("POST", "/api/games", body);
    if (study && game.study) study.index = game.study.position; // the place in this participant's order
  } catch (e) {
    $("setup-msg").innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`;
    return;
  } finally {
    $("start").disabled = false;
  }
  const lib = libraries.find((l) => l.name === game.human.library);
  ids = lib ? lib.ores.map((o) => o.id) : [];
  k = 0;
  y = Math.floor((game.human.bin_size[1] - 1) / 2);
  armed = null;
  $("h-name").textContent = game.player;
  $("a-name").textContent = game.agent.policy;
  $("h-over").hidden = true;
  $("next-wrap").classList.toggle("hidden", game.human.mode !== "op2s");
  setStatus("h-status", "Your move: place the ore.", "");
  chrome = null;
  render();
  $("human").focus({ preventScroll: true });
  // the board, the ore, its rotations and the drop button in sight
  if (!inView($("human")) || !inView($("drop"))) $("human").closest(".card").scrollIntoView({ block: "start" });
}

function inView(el) {
  const r = el.getBoundingClientRect();
  return r.top >= 0 && r.bottom <= window.innerHeight && r.left >= 0 && r.right <= document.documentElement.clientWidth;
}

// ---------------------------------------------------------------- preview from NFM + mask
// boards up to 460 px, narrower on a phone (the card's padding and the page's margins); when
// the arena is one column, also short enough that the board's card and the ore's card under
// it fit the screen's height (what else they hold is measured once a game, so the board does
// not jump when a status line wraps)
function boardSide() {
  const wide = Math.min(460, document.documentElement.clientWidth - 64);
  const cols = getComputedStyle($("arena")).gridTemplateColumns.trim().split(/\s+/).length;
  if (cols > 1) return Math.max(120, wide);
  if (chrome === null) {
    const card = $("human").closest(".card");
    chrome = card.offsetHeight - $("human").offsetHeight + $("orecard").offsetHeight + 24;
  }
  return Math.max(120, Math.min(wide, window.innerHeight - chrome));
}

function orePx(big) { return phone.matches ? (big ? 64 : 48) : (big ? 120 : 80); }

function rotationRows(state, kk) { return state.ore.rotations[kk]; }

function preview() {
  const s = game.human;
  if (!s.ore || s.done) return null;
  const W = s.bin_size[1];
  const rows = rotationRows(s, k);
  const h = rows.length, w = rows[0].length;
  y = Math.max(0, Math.min(W - w, y));
  // the server sends the rotation a move is played as and every landing row: no packing
  // rule is re-derived here
  const kk = s.ore.canonical[k];
  const ok = s.mask[kk * W + y];
  const x = ok ? s.landing[kk][y] : 0;
  const cells = [];
  for (let i = 0; i < h; i++) for (let j = 0; j < w; j++) if (rows[i][j] === "1") cells.push([x + i, y + j]);
  return { cells, ok, rotation: kk, column: y, x };
}

// ---------------------------------------------------------------- drawing
function drawEmpty() {
  const empty = { bin_size: [20, 20], bin: Array(20).fill("0".repeat(20)), placements: [] };
  const side = boardSide();
  drawBoard($("human"), empty, { top: HINT, maxW: side, maxH: side });
  drawBoard($("agent"), empty, { top: HINT, maxW: side, maxH: side });
  drawOre($("cur"), ["0"], "#cbd5e1", orePx(true));
  drawOre($("nxt"), ["0"], "#cbd5e1", orePx(false));
}

function render() {
  if (!game) return;
  window.orepackGame = game; // for scripts and the browser tests
  const h = game.human, a = game.agent;
  const pv = preview();
  const side = boardSide();
  const cs = drawBoard($("human"), h, { ids, top: HINT, ghost: pv, maxW: side, maxH: side });
  drawHints($("human"), h, cs);
  const last = a.placements.length ? a.placements[a.placements.length - 1].cells : [];
  drawBoard($("agent"), a, { ids, top: HINT, highlight: last, maxW: side, maxH: side });
  $("h-pd").textContent = pct(h.pd);
  $("a-pd").textContent = pct(a.pd);
  $("h-bar").style.width = `${100 * h.pd}%`;
  $("a-bar").style.width = `${100 * a.pd}%`;
  $("h-counts").textContent = `placed ${h.placed} · set aside ${h.misfits} · moves ${h.steps}`;
  $("a-counts").textContent = `placed ${a.placed} · set aside ${a.misfits} · moves ${a.steps}` +
    (a.decision_ms != null ? ` · ${a.decision_ms.toFixed(1)} ms per decision` : "");
  if (h.ore && !h.done && !game.done) {
    drawOre($("cur"), rotationRows(h, k), colorOf(h.ore.id, ids), orePx(true));
    $("cur-name").textContent = `${h.ore.id} · ${h.ore.area} cells`;
  } else {
    drawOre($("cur"), ["0"], "#cbd5e1", orePx(true));
    $("cur-name").textContent = "—";
  }
  $("rot").textContent = `k = ${k} · ${90 * k}°`;
  if (h.next_ore && !h.done && !game.done) {
    drawOre($("nxt"), h.next_ore.rows, colorOf(h.next_ore.id, ids), orePx(false));
    $("nxt-name").textContent = `next: ${h.next_ore.id}`;
  } else {
    // game over (or no next ore): the panels show nothing left to place
    drawOre($("nxt"), ["0"], "#cbd5e1", orePx(false));
    $("nxt-name").textContent = "—";
  }
  $("drop").disabled = !pv || busy;
  $("a-status").textContent = a.done ? "Agent finished." : `Agent on its ${a.placed + a.misfits + 1}. ore`;
  if (game.done) showEnd();
  updateChart();
}

function drawHints(canvas, s, cs) {
  if (!s.ore || s.done) return;
  const W = s.bin_size[1];
  const kk = s.ore.canonical[k];
  const g = canvas.getContext("2d");
  for (let c = 0; c < W; c++) {
    g.fillStyle = s.mask[kk * W + c] ? "#14b8a6" : "#e2e8f0";
    g.fillRect(c * cs + 1, 1, cs - 2, HINT - 3);
  }
}

function showEnd() {
  const h = game.human.pd, a = game.agent.pd;
  const verdict = h > a + 1e-9 ? "You beat the agent!" : h < a - 1e-9 ? "The agent wins this one." : "A tie.";
  // under the board, not over it: the final board stays in sight
  const lastSeed = study && !study.practice && study.index + 1 >= study.seeds; // then the completion page
  const over = $("h-over");
  over.innerHTML = `<div class="verdict">${verdict}</div>
    <div class="mono">you ${pct(h)} · agent ${pct(a)}</div>
    <div class="row">${lastSeed ? "" : `<button class="btn primary" id="again">${study ? (study.practice ? "Practice again" : "Next seed") : "Play again"}</button>`}
    <a class="btn" id="replay" href="/replay/${encodeURIComponent(game.id)}">Replay with analysis</a>
    ${study ? `<a class="btn${lastSeed ? " primary" : ""}" id="study-next" href="/study/${encodeURIComponent(study.id)}">${lastSeed ? "Finish: your completion code" : "Study results"}</a>` : `<a class="btn" href="/leaderboard">Leaderboard</a>`}</div>`;
  if (lastSeed) $("start").classList.add("hidden"); // nothing left to play in this study
  const first = over.hidden;
  over.hidden = false;
  if (first && !inView(over)) over.scrollIntoView({ block: "nearest" });
  if ($("again")) $("again").onclick = () => { if (!study) $("seed").value = randomSeed(); start(); };
  setStatus("h-status", "Game over: recorded on the leaderboard.", "ok");
  loadTop();
}

function updateChart() {
  const hh = game.human.pd_history, aa = game.agent.pd_history;
  const n = Math.max(hh.length, aa.length);
  const xs = Array.from({ length: n }, (_, i) => i);
  const data = [xs, xs.map((i) => (i < hh.length ? hh[i] : null)), xs.map((i) => (i < aa.length ? aa[i] : null))];
  if (!chart) {
    const el = $("chart");
    // Both lines stay readable where they coincide (same ores placed alike): yours is a wide
    // band drawn first, the agent's a thin dashed line drawn over it; the legend names both.
    chart = new uPlot({
      width: el.clientWidth || 560, height: 220,
      scales: { x: { time: false }, y: { range: [0, 1] } },
      legend: { show: true, live: true },
      axes: [{ label: "move" }, { label: "PD", values: (u, v) => v.map((t) => `${Math.round(t * 100)}%`) }],
      series: [{ label: "move" },
        { label: "you (wide band)", stroke: "rgba(13,148,136,0.55)", width: 7, value: (u, v) => (v == null ? "—" : pct(v)) },
        { label: "agent (dashed)", stroke: "#4338ca", width: 2, dash: [7, 5], value: (u, v) => (v == null ? "—" : pct(v)) }],
    }, data, el);
    window.orepackChart = chart; // for the browser tests
    window.addEventListener("resize", () => chart.setSize({ width: el.clientWidth, height: 220 }));
  } else {
    chart.setData(data);
  }
}

function setStatus(id, text, kind) {
  const el = $(id);
  el.textContent = text;
  el.className = `status-line ${kind}`;
}

// ---------------------------------------------------------------- input
function onMouse(ev) {
  if (!game || !game.human.ore) return;
  const r = ev.currentTarget.getBoundingClientRect();
  const W = game.human.bin_size[1];
  const cs = r.width / W;
  const c = Math.floor((ev.clientX - r.left) / cs);
  const w = rotationRows(game.human, k)[0].length;
  const ny = Math.max(0, Math.min(W - w, c - Math.floor((w - 1) / 2)));
  if (ny !== y) { y = ny; render(); }
}

// a mouse click drops where the pointer previews; a tap previews, a second tap there drops
function onBoardClick(ev) {
  if (!game || game.human.done || busy) return;
  onMouse(ev);
  if (pointer === "mouse") { drop(); return; }
  if (armed && armed.k === k && armed.y === y) { drop(); return; }
  armed = { k, y };
  const pv = preview();
  if (!pv) return;
  setStatus("h-status", pv.ok ? `Column ${pv.column}, rotation ${k}: tap again (or Drop) to place it here.`
    : `Rotation ${k}, column ${pv.column}: the ore does not fit there (masked); tap another column.`, pv.ok ? "" : "err");
}

function rotate(d) {
  if (!game || !game.human.ore) return;
  k = (k + d + 4) % 4;
  armed = null;
  render();
}

function onKey(ev) {
  if (!game || game.human.done) return;
  const t = ev.target;
  if (t && (t.tagName === "INPUT" || t.tagName === "SELECT")) return;
  const W = game.human.bin_size[1];
  switch (ev.key) {
    case "ArrowLeft": case "a": y = Math.max(0, y - 1); break;
    case "ArrowRight": case "d": y = Math.min(W - 1, y + 1); break;
    case "ArrowUp": case "q": case "w": rotate(1); ev.preventDefault(); return;
    case "e": rotate(-1); ev.preventDefault(); return;
    case " ": case "Enter": case "ArrowDown": case "s": ev.preventDefault(); drop(); return;
    default: return;
  }
  ev.preventDefault();
  render();
}

async function drop() {
  if (!game || busy || game.human.done) return;
  const pv = preview();
  if (!pv) return;
  if (!pv.ok) {
    setStatus("h-status", `Rotation ${k}, column ${pv.column}: the ore does not fit there (masked).`, "err");
    return;
  }
  busy = true;
  armed = null;
  try {
    game = await api("POST", `/api/games/${game.id}/move`, { rotation: pv.rotation, column: pv.column });
    setStatus("h-status", game.human.done ? "Your bin is full." : "Placed. Next ore.", "ok");
  } catch (e) {
    setStatus("h-status", e.message, "err");
    if (e.status === 404) toast("This game expired; start a new one.", "err");
  } finally {
    busy = false;
    render();
  }
}

// ---------------------------------------------------------------- leaderboard
async function loadTop() {
  try {
    const rows = await api("GET", "/api/leaderboard?limit=8");
    const tb = document.querySelector("#board-top tbody");
    tb.innerHTML = rows.length ? "" : `<tr><td colspan="6" class="muted">No finished games yet: be the first.</td></tr>`;
    rows.forEach((r, i) => {
      const tr = document.createElement("tr");
      if (game && r.id === game.id) tr.className = "me";
      tr.innerHTML = `<td>${i + 1}</td><td>${escapeHtml(r.player)}</td><td class="num">${pct(r.human_pd)}</td>
        <td class="num">${pct(r.agent_pd)}</td><td>${escapeHtml(r.policy)}</td>
        <td class="small muted">${escapeHtml(r.library)} ${escapeHtml(r.instance || "all")} · ${r.mode} · ${r.seed == null ? "study game" : `seed ${r.seed}`}</td>`;
      tb.appendChild(tr);
    });
  } catch (e) { /* the table stays as it was */ }
}
