// Draw an ore on a grid (or read it from a photo) and save it into the user library.
import { PALETTE, api, drawOre, escapeHtml, mountTopbar } from "./common.js";

const $ = (id) => document.getElementById(id);
let N = 8;
let grid = [];
let painting = null; // 1 paint, 0 erase
let cs = 36;

init();

async function init() {
  const topbar = mountTopbar();
  reset(8);
  const c = $("editor");
  c.addEventListener("mousedown", (ev) => {
    ev.preventDefault();
    const cell = at(ev);
    if (!cell) return;
    painting = ev.button === 2 || ev.shiftKey ? 0 : (grid[cell[0]][cell[1]] && ev.button === 0 && !ev.shiftKey ? 0 : 1);
    clearMessages();
    set(cell, painting);
  });
  c.addEventListener("mousemove", (ev) => { if (painting !== null) { const cell = at(ev); if (cell) set(cell, painting); } });
  window.addEventListener("mouseup", () => { painting = null; });
  c.addEventListener("contextmenu", (ev) => ev.preventDefault());
  $("size").onchange = () => { clearMessages(); reset(parseInt($("size").value, 10), true); };
  $("clear").onclick = () => { clearMessages(); reset(N); };
  $("invert").onclick = () => { clearMessages(); grid = grid.map((r) => r.map((v) => 1 - v)); draw(); };
  $("rotate").onclick = () => { clearMessages(); grid = grid[0].map((_, j) => grid.map((r) => r[N - 1 - j])); draw(); };
  $("random").onclick = () => { clearMessages(); randomOre(); };
  $("save").onclick = save;
  $("name").addEventListener("keydown", (ev) => { if (ev.key === "Enter") save(); });
  $("photo-form").onsubmit = (ev) => { ev.preventDefault(); perceive(); };
  loadLibrary();
  // one default for the photo settings: the lab's (GET /api/lab), which the API also applies
  const info = await topbar;
  const d = info && info.perception_defaults;
  if (d) {
    for (const [id, v] of [["unit", d.unit_mm], ["marker", d.marker_mm]]) {
      if ($(id).value === "") $(id).value = String(v);
      $(id).placeholder = String(v);
    }
  }
}

function reset(n, keep = false) {
  const old = grid;
  N = n;
  grid = Array.from({ length: N }, (_, i) => Array.from({ length: N }, (_, j) => (keep && old[i] && old[i][j]) || 0));
  // 360 px, narrower on a phone (the card's padding and the page's margins)
  const px = Math.min(360, document.documentElement.clientWidth - 72);
  cs = Math.max(10, Math.floor(px / N));
  draw();
}

function at(ev) {
  const r = $("editor").getBoundingClientRect();
  const i = Math.floor((ev.clientY - r.top) / cs), j = Math.floor((ev.clientX - r.left) / cs);
  return i >= 0 && j >= 0 && i < N && j < N ? [i, j] : null;
}

function set([i, j], v) {
  if (grid[i][j] === v) return;
  grid[i][j] = v;
  draw();
}

function bbox() {
  let r0 = N, r1 = -1, c0 = N, c1 = -1;
  for (let i = 0; i < N; i++) for (let j = 0; j < N; j++) if (grid[i][j]) {
    r0 = Math.min(r0, i); r1 = Math.max(r1, i); c0 = Math.min(c0, j); c1 = Math.max(c1, j);
  }
  return r1 < 0 ? null : { r0, r1, c0, c1 };
}

function rows() {
  const b = bbox();
  if (!b) return [];
  const out = [];
  for (let i = b.r0; i <= b.r1; i++) out.push(grid[i].slice(b.c0, b.c1 + 1).join(""));
  return out;
}

function draw() {
  const c = $("editor");
  const dpr = window.devicePixelRatio || 1;
  c.width = N * cs * dpr; c.height = N * cs * dpr;
  c.style.width = `${N * cs}px`; c.style.height = `${N * cs}px`;
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.fillStyle = "#f8fafc";
  g.fillRect(0, 0, N * cs, N * cs);
  const b = bbox();
  if (b) {
    g.fillStyle = "rgba(13,148,136,0.07)";
    g.fillRect(b.c0 * cs, b.r0 * cs, (b.c1 - b.c0 + 1) * cs, (b.r1 - b.r0 + 1) * cs);
  }
  for (let i = 0; i < N; i++) for (let j = 0; j < N; j++) if (grid[i][j]) {
    g.fillStyle = "#0d9488";
    g.fillRect(j * cs + 1, i * cs + 1, cs - 2, cs - 2);
  }
  g.strokeStyle = "#e2e8f0";
  g.lineWidth = 1;
  g.beginPath();
  for (let i = 0; i <= N; i++) { g.moveTo(0, i * cs + 0.5); g.lineTo(N * cs, i * cs + 0.5); g.moveTo(i * cs + 0.5, 0); g.lineTo(i * cs + 0.5, N * cs); }
  g.stroke();
  if (b) {
    g.strokeStyle = "#0f766e";
    g.setLineDash([5, 4]);
    g.strokeRect(b.c0 * cs + 1, b.r0 * cs + 1, (b.c1 - b.c0 + 1) * cs - 2, (b.r1 - b.r0 + 1) * cs - 2);
    g.setLineDash([]);
  }
  const rs = rows();
  $("area").textContent = rs.join("").split("").filter((v) => v === "1").length;
  $("box").textContent = b ? `bounding box ${rs.length} × ${rs[0].length} cells` : "empty";
  $("rows").textContent = rs.length ? rs.join("\n") : "(empty)";
}

function loadRows(rs) {
  const n = Math.max(rs.length, rs[0].length);
  const size = [4, 6, 8, 10, 12, 16, 20].find((s) => s >= n) || 20;
  $("size").value = String(size);
  reset(size);
  const oi = Math.floor((size - rs.length) / 2), oj = Math.floor((size - rs[0].length) / 2);
  rs.forEach((r, i) => [...r].forEach((v, j) => { if (i + oi < size && j + oj < size) grid[i + oi][j + oj] = v === "1" ? 1 : 0; }));
  draw();
}

function randomOre() {
  // a blob grown from the centre (only to get started quickly)
  const n = Math.min(N, 6);
  reset(N);
  const c = Math.floor(N / 2);
  const cells = [[c, c]];
  grid[c][c] = 1;
  const target = Math.floor(n * n * 0.5);
  while (cells.length < target) {
    const [i, j] = cells[Math.floor(Math.random() * cells.length)];
    const [di, dj] = [[1, 0], [-1, 0], [0, 1], [0, -1]][Math.floor(Math.random() * 4)];
    const a = i + di, b = j + dj;
    if (a < c - n / 2 || b < c - n / 2 || a >= c + n / 2 || b >= c + n / 2 || a < 0 || b < 0 || a >= N || b >= N || grid[a][b]) continue;
    grid[a][b] = 1;
    cells.push([a, b]);
  }
  draw();
}

function msg(id, text, kind) {
  $(id).innerHTML = `<div class="msg ${kind}">${text}</div>`;
}

/** A new action starts: the messages of the previous ones are stale. */
function clearMessages() {
  for (const id of ["save-msg", "photo-msg"]) $(id).innerHTML = "";
}

async function save() {
  const name = $("name").value.trim();
  const rs = rows();
  clearMessages();
  if (!rs.length) return msg("save-msg", "Paint at least one cell first.", "err");
  if (!name) return msg("save-msg", "Give the ore a name.", "err");
  $("save").disabled = true;
  try {
    const r = await api("POST", "/api/ores", { name, rows: rs, kind: lastPhoto ? "photo" : "drawn" });
    msg("save-msg", `Saved <b>${escapeHtml(r.ore.id)}</b> (${r.ore.area} cells) into your library.`, "ok");
    $("name").value = "";
    lastPhoto = false;
    loadLibrary();
  } catch (e) {
    msg("save-msg", escapeHtml(e.message), "err");
  } finally {
    $("save").disabled = false;
  }
}

let lastPhoto = false;
async function perceive() {
  clearMessages();
  $("photo-debug").classList.add("hidden");
  const f = $("file").files[0];
  if (!f) return msg("photo-msg", "Choose a PNG or JPEG first.", "err");
  const form = new FormData();
  form.append("file", f);
  form.append("kind", "ore");
  if ($("unit").value !== "") form.append("unit_mm", $("unit").value);
  if ($("marker").value !== "") form.append("marker_mm", $("marker").value);
  if ($("threshold").value !== "") form.append("threshold", $("threshold").value);
  form.append("debug", "true");
  msg("photo-msg", "Reading the photo…", "info");
  try {
    const r = await api("POST", "/api/ores/perceive", undefined, { form });
    loadRows(r.rows);
    lastPhoto = true;
    msg("photo-msg", `Read a ${r.shape[0]} × ${r.shape[1]} ore of ${r.area_cells} cells in ${Math.round(r.ms)} ms. It is in the editor: touch it up, name it and save.`, "ok");
    showDetected(r);
  } catch (e) {
    msg("photo-msg", escapeHtml(e.message), "err");
  }
}

/** What perception found (marker, axes, outline, grid, cells) and the scale it used, so a
 * wrong marker or cell size shows at once (a grid that does not match the ore). */
function showDetected(r) {
  const sc = r.scale || {};
  const parts = [];
  if (sc.marker_mm != null) parts.push(`marker ${sc.marker_mm} mm = ${sc.marker_px} px`);
  if (sc.px_per_mm != null) parts.push(`${sc.px_per_mm.toFixed(2)} px/mm`);
  if (sc.unit_mm != null) parts.push(`cell ${sc.unit_mm} mm = ${sc.unit_px.toFixed(1)} px`);
  if (sc.threshold != null) parts.push(`coverage threshold ${sc.threshold}`);
  $("photo-scale").textContent = `Detected: the marker (green) with its axes (red: columns, blue: rows, one marker side long), the ore's outline (red), the grid of cells (orange) and the occupied cells (tinted). Scale used: ${parts.join(" · ")}.`;
  if (r.debug_png) {
    $("photo-debug-img").src = r.debug_png;
    $("photo-debug-img").classList.remove("hidden");
  } else {
    $("photo-debug-img").classList.add("hidden");
  }
  $("photo-debug").classList.remove("hidden");
}

async function loadLibrary() {
  const box = $("thumbs");
  try {
    const lib = await api("GET", "/api/ores");
    $("lib-file").innerHTML = `Saved on the lab's machine as <code>user_library.json</code> in its data folder (the start-up lines of <code>orepack lab</code> say where), an ordinary library file for <code>orepack evaluate --library</code>. You can delete the ores you saved.`;
    box.innerHTML = lib.ores.length ? "" : `<p class="muted small" style="grid-column:1/-1">No ores yet. Draw one and save it.</p>`;
    $("play-mine").classList.toggle("hidden", !lib.ores.length);
    lib.ores.forEach((o, i) => {
      const d = document.createElement("div");
      d.className = "thumb";
      d.dataset.name = o.id;
      d.innerHTML = `${o.mine ? `<button class="del" title="delete ${escapeHtml(o.id)}">×</button>` : ""}<canvas></canvas>
        <div class="name" title="${escapeHtml(o.id)}">${escapeHtml(o.id)}</div>
        <div class="meta">${o.rows.length}×${o.rows[0].length} · ${o.area} cells · ${o.kind}</div>`;
      drawOre(d.querySelector("canvas"), o.rows, PALETTE[i % PALETTE.length], 80, 14);
      d.querySelector("canvas").onclick = () => { loadRows(o.rows); $("name").value = ""; };
      if (o.mine) d.querySelector(".del").onclick = async () => {
        clearMessages();
        if (!confirm(`Delete ${o.id} from your library?`)) return;
        try { await api("DELETE", `/api/ores/${encodeURIComponent(o.id)}`); loadLibrary(); } catch (e) { msg("save-msg", escapeHtml(e.message), "err"); }
      };
      box.appendChild(d);
    });
  } catch (e) {
    box.innerHTML = `<div class="msg err">${escapeHtml(e.message)}</div>`;
  }
}
