// orepack lab: helpers shared by the pages (REST calls, the top bar, canvases).
// Plain ES modules, no build step.

export const PALETTE = [
  "#4285f4", "#ea4335", "#34a853", "#ab47bc", "#00acc1", "#ff7043", "#5c6bc0", "#f06292",
  "#26a69a", "#8d6e63", "#78909c", "#7cb342", "#29b6f6", "#ec407a", "#7e57c2", "#00897b",
  "#c62828", "#1565c0", "#2e7d32", "#6a1b9a",
];

/** Call the API; resolves to the JSON body, rejects with an Error carrying the server's message. */
export async function api(method, path, body, { form } = {}) {
  const opts = { method, headers: {}, credentials: "same-origin" };
  if (form) {
    opts.body = form;
  } else if (body !== undefined) {
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(path, opts);
  } catch (e) {
    throw new Error("the lab server cannot be reached (is `orepack lab` still running?)");
  }
  if (res.status === 204) return null;
  let data = null;
  const text = await res.text();
  try { data = text ? JSON.parse(text) : null; } catch { data = { detail: text }; }
  if (!res.ok) {
    const err = new Error(describe(data, res.status));
    err.status = res.status;
    throw err;
  }
  return data;
}

function describe(data, status) {
  const d = data && data.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) {
    return d.map((e) => `${(e.loc || []).filter((p) => p !== "body").join(".")}: ${e.msg}`).join("; ");
  }
  return `request failed (HTTP ${status})`;
}

let toastTimer = null;
/** A short message in the corner. */
export function toast(text, kind = "") {
  let el = document.getElementById("toast");
  if (!el) {
    el = document.createElement("div");
    el.id = "toast";
    el.setAttribute("role", "status");
    document.body.appendChild(el);
  }
  el.textContent = text;
  el.className = "show " + kind;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => { el.className = kind; }, 3800);
}

/** The lab's status in the top bar (Viser link, optional parts). Returns /api/lab. */
export async function topbar() {
  const here = location.pathname.replace(/\/$/, "") || "/";
  for (const a of document.querySelectorAll(".nav a")) {
    // a section's link is active on its pages too (Studies on /study/ID)
    const section = a.dataset.section;
    if (a.getAttribute("href") === here || (section && here.startsWith(section))) a.classList.add("active");
  }
  try {
    const info = await api("GET", "/api/lab");
    const v = document.getElementById("viser-link");
    if (v) {
      if (info.viser_port) {
        v.href = viserUrl(info);
        v.title = "Open the 3D Viser view";
      } else {
        v.classList.add("hidden");
      }
    }
    const st = document.getElementById("lab-status");
    if (st) st.innerHTML = `<span class="dot"></span>lab running`;
    return info;
  } catch (e) {
    const st = document.getElementById("lab-status");
    if (st) st.innerHTML = `<span class="dot off"></span>offline`;
    return null;
  }
}

export function viserUrl(info) {
  return `${location.protocol}//${location.hostname}:${info.viser_port}/`;
}

export function colorOf(oreId, ids) {
  const i = ids.indexOf(oreId);
  return i < 0 ? "#94a3b8" : PALETTE[i % PALETTE.length];
}

/** Cells per pixel for a board drawn inside maxW x maxH pixels. */
export function cellSize(L, W, maxW, maxH) {
  return Math.max(4, Math.floor(Math.min(maxW / W, maxH / L)));
}

/**
 * Draw a board: the bin state, each placement in its ore's colour, optional highlight
 * (the last placement) and ghost (a preview).
 */
export function drawBoard(canvas, state, opt = {}) {
  const [L, W] = state.bin_size;
  const cs = opt.cell || cellSize(L, W, opt.maxW || 440, opt.maxH || 440);
  const top = opt.top || 0; // rows of pixels above the bin (column hints)
  const dpr = window.devicePixelRatio || 1;
  canvas.width = W * cs * dpr;
  canvas.height = (L * cs + top) * dpr;
  canvas.style.width = `${W * cs}px`;
  canvas.style.height = `${L * cs + top}px`;
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, W * cs, L * cs + top);
  g.fillStyle = "#f8fafc";
  g.fillRect(0, top, W * cs, L * cs);
  const ids = opt.ids || [];
  // occupied cells without a known placement (should not happen) in grey
  g.fillStyle = "#94a3b8";
  state.bin.forEach((row, x) => {
    for (let y = 0; y < W; y++) if (row[y] === "1") g.fillRect(y * cs, top + x * cs, cs, cs);
  });
  for (const p of state.placements || []) {
    g.fillStyle = colorOf(p.ore, ids);
    for (const [x, y] of p.cells) g.fillRect(y * cs, top + x * cs, cs, cs);
  }
  // grid
  g.strokeStyle = "rgba(15,23,42,0.08)";
  g.lineWidth = 1;
  g.beginPath();
  for (let x = 0; x <= L; x++) { g.moveTo(0, top + x * cs + 0.5); g.lineTo(W * cs, top + x * cs + 0.5); }
  for (let y = 0; y <= W; y++) { g.moveTo(y * cs + 0.5, top); g.lineTo(y * cs + 0.5, top + L * cs); }
  g.stroke();
  // ore outlines: a border where neighbouring cells belong to different placements
  const owner = new Int32Array(L * W).fill(-1);
  (state.placements || []).forEach((p, i) => { for (const [x, y] of p.cells) owner[x * W + y] = i; });
  g.strokeStyle = "rgba(15,23,42,0.55)";
  g.lineWidth = Math.max(1, cs / 10);
  g.beginPath();
  for (let x = 0; x < L; x++) for (let y = 0; y < W; y++) {
    const o = owner[x * W + y];
    if (o < 0) continue;
    const X = y * cs, Y = top + x * cs;
    if (x === 0 || owner[(x - 1) * W + y] !== o) { g.moveTo(X, Y); g.lineTo(X + cs, Y); }
    if (x === L - 1 || owner[(x + 1) * W + y] !== o) { g.moveTo(X, Y + cs); g.lineTo(X + cs, Y + cs); }
    if (y === 0 || owner[x * W + y - 1] !== o) { g.moveTo(X, Y); g.lineTo(X, Y + cs); }
    if (y === W - 1 || owner[x * W + y + 1] !== o) { g.moveTo(X + cs, Y); g.lineTo(X + cs, Y + cs); }
  }
  g.stroke();
  if (opt.highlight && opt.highlight.length) {
    g.strokeStyle = "#f59e0b";
    g.lineWidth = Math.max(2, cs / 5);
    for (const [x, y] of opt.highlight) g.strokeRect(y * cs + 1, top + x * cs + 1, cs - 2, cs - 2);
  }
  if (opt.ghost) {
    const { cells, ok } = opt.ghost;
    g.fillStyle = ok ? "rgba(13,148,136,0.45)" : "rgba(220,38,38,0.30)";
    g.strokeStyle = ok ? "#0f766e" : "#b91c1c";
    g.lineWidth = 2;
    for (const [x, y] of cells) {
      if (x < 0 || y < 0 || x >= L || y >= W) continue;
      g.fillRect(y * cs, top + x * cs, cs, cs);
      g.strokeRect(y * cs + 1, top + x * cs + 1, cs - 2, cs - 2);
    }
  }
  // bin walls
  g.strokeStyle = "#334155";
  g.lineWidth = 2;
  g.strokeRect(1, top + 1, W * cs - 2, L * cs - 2);
  return cs;
}

/** Draw an ore (rows of "0"/"1") centred in a canvas of size px x px. */
export function drawOre(canvas, rows, color = "#0d9488", px = 96, maxCell = 18) {
  const h = rows.length, w = rows[0].length;
  const cs = Math.max(3, Math.min(maxCell, Math.floor((px - 8) / Math.max(h, w))));
  const dpr = window.devicePixelRatio || 1;
  canvas.width = px * dpr;
  canvas.height = px * dpr;
  canvas.style.width = `${px}px`;
  canvas.style.height = `${px}px`;
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, px, px);
  const ox = Math.floor((px - w * cs) / 2), oy = Math.floor((px - h * cs) / 2);
  for (let i = 0; i < h; i++) for (let j = 0; j < w; j++) {
    if (rows[i][j] !== "1") continue;
    g.fillStyle = color;
    g.fillRect(ox + j * cs, oy + i * cs, cs, cs);
    g.strokeStyle = "rgba(255,255,255,0.55)";
    g.lineWidth = 1;
    g.strokeRect(ox + j * cs + 0.5, oy + i * cs + 0.5, cs - 1, cs - 1);
  }
}

export function pct(v) {
  return `${(100 * v).toFixed(1)} %`;
}

export function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

/** The top bar markup (same on every page). */
export const TOPBAR = `
<a class="brand" href="/"><span class="logo"></span>orepack lab</a>
<nav class="nav">
  <a href="/play">Human vs agent</a>
  <a href="/draw">Draw &amp; upload ores</a>
  <a href="/leaderboard">Leaderboard</a>
  <a href="/study/new" data-section="/study/">Studies</a>
  <a href="/viser">3D view</a>
  <a href="/docs">API</a>
</nav>
<div class="right"><span id="lab-status"><span class="dot off"></span>connecting…</span>
<a id="viser-link" class="btn icon" style="color:#e2e8f0;border-color:#334155;background:#1e293b" target="_blank" rel="noopener">Viser ↗</a></div>`;

export function mountTopbar() {
  const el = document.querySelector("header.topbar");
  if (el) el.innerHTML = TOPBAR;
  return topbar();
}
