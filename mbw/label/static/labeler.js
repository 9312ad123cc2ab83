// mbw label, "Label" and "Review": every view of one frame side by side on canvases.
// Label: click joints in skeleton order, ghost points from the shape prior, flags.
// Review: the run's labels coloured by status; drag to correct (corrections become manual labels).
"use strict";

const PAGE = document.body.dataset.page; // "label" or "review"
const COLORS = { manual: "#4fc3f7", ghost: "#ffffff", accepted: "#66bb6a", corrected: "#ffa726",
                 rejected: "#ef5350", flag: "#ff1744", bone: "#4fc3f7" };
const HIT = 9; // px: how close a press must be to grab a point

const S = {
  info: null, names: [], bones: [], pairs: [], V: 0, P: 0,
  frames: [], pos: 0, frame: null,
  W: null, version: null, ghosts: null, source: [], flags: [], run: null,
  cursor: [], active: 0, undo: [], views: [], saving: Promise.resolve(), review: null,
};

// ----------------------------------------------------------------- the canvas of one view
class View {
  constructor(parent, index, name) {
    this.index = index;
    this.el = document.createElement("div");
    this.el.className = "view";
    // two layers: the image (redrawn only when it, the zoom or the pan change) and the points
    this.bg = document.createElement("canvas");
    this.canvas = document.createElement("canvas");
    this.canvas.dataset.view = index;
    const label = document.createElement("div");
    label.className = "label";
    label.textContent = name;
    this.el.append(this.bg, this.canvas, label);
    parent.appendChild(this.el);
    this.ctx = this.canvas.getContext("2d");
    this.bgCtx = this.bg.getContext("2d");
    this.bgKey = "";
    this.img = null;
    this.scale = 1; this.ox = 0; this.oy = 0; this.fitted = false;
    this.drag = null;
    this.canvas.addEventListener("mousedown", (e) => this.down(e));
    window.addEventListener("mousemove", (e) => this.move(e));
    window.addEventListener("mouseup", (e) => this.up(e));
    this.canvas.addEventListener("wheel", (e) => this.wheel(e), { passive: false });
    this.canvas.addEventListener("contextmenu", (e) => e.preventDefault());
    this.canvas.addEventListener("mouseenter", () => setActive(index));
  }

  resize() {
    const r = this.el.getBoundingClientRect();
    this.canvas.width = this.bg.width = Math.max(1, Math.floor(r.width - 4));
    this.canvas.height = this.bg.height = Math.max(1, Math.floor(r.height - 4));
    this.bgKey = "";
    if (!this.fitted) this.fit();
  }

  fit() {
    if (!this.img) return;
    const s = Math.min(this.canvas.width / this.img.width, this.canvas.height / this.img.height);
    this.scale = s;
    this.ox = (this.canvas.width - this.img.width * s) / 2;
    this.oy = (this.canvas.height - this.img.height * s) / 2;
    this.fitted = true;
  }

  toImage(e) {
    const r = this.canvas.getBoundingClientRect();
    const sx = (e.clientX - r.left) * (this.canvas.width / r.width);
    const sy = (e.clientY - r.top) * (this.canvas.height / r.height);
    return [(sx - this.ox) / this.scale, (sy - this.oy) / this.scale, sx, sy];
  }

  toScreen(p) { return [p[0] * this.scale + this.ox, p[1] * this.scale + this.oy]; }

  nearest(sx, sy) {
    // the closest drawn point within HIT px: {joint, kind}
    let best = null, bestD = HIT;
    for (const [kind, pts] of drawnSets(this.index)) {
      pts.forEach((p, j) => {
        if (!p) return;
        const [x, y] = this.toScreen(p);
        const d = Math.hypot(x - sx, y - sy);
        if (d < bestD) { bestD = d; best = { joint: j, kind }; }
      });
    }
    return best;
  }

  down(e) {
    const [x, y, sx, sy] = this.toImage(e);
    setActive(this.index);
    if (e.button === 1 || e.button === 2 || e.shiftKey) {
      this.drag = { pan: true, sx: e.clientX, sy: e.clientY, ox: this.ox, oy: this.oy };
      e.preventDefault();
      return;
    }
    if (e.button !== 0) return;
    const hit = this.nearest(sx, sy);
    this.drag = { pan: false, hit, start: [x, y], moved: false, sx: e.clientX, sy: e.clientY };
    e.preventDefault();
  }

  move(e) {
    const d = this.drag;
    if (!d) return;
    if (d.pan) {
      const k = this.canvas.width / this.canvas.getBoundingClientRect().width;
      this.ox = d.ox + (e.clientX - d.sx) * k;
      this.oy = d.oy + (e.clientY - d.sy) * k;
      this.draw();
      return;
    }
    if (Math.hypot(e.clientX - d.sx, e.clientY - d.sy) > 3) d.moved = true;
    if (d.moved && d.hit) {
      const [x, y] = this.toImage(e);
      d.live = [x, y];
      this.draw();
    }
  }

  up(e) {
    const d = this.drag;
    if (!d) return;
    this.drag = null;
    if (d.pan) return;
    const [x, y] = this.toImage(e);
    if (d.hit && d.moved) {
      setPoint(this.index, d.hit.joint, [x, y], "drag");
    } else if (!d.moved && PAGE === "label") { // a click always places the current joint
      if (x < 0 || y < 0 || x > this.img.width || y > this.img.height) return;
      setPoint(this.index, S.cursor[this.index], [x, y], "click");
    }
  }

  wheel(e) {
    e.preventDefault();
    const [x, y, sx, sy] = this.toImage(e);
    const f = Math.exp(-e.deltaY * 0.0015);
    this.scale *= f;
    this.ox = sx - x * this.scale;
    this.oy = sy - y * this.scale;
    this.draw();
  }

  drawImage() {
    const key = [this.img && this.img.src, this.scale, this.ox, this.oy, this.bg.width, this.bg.height].join();
    if (key === this.bgKey) return;
    this.bgKey = key;
    const b = this.bgCtx;
    b.setTransform(1, 0, 0, 1, 0, 0);
    b.fillStyle = "#000";
    b.fillRect(0, 0, this.bg.width, this.bg.height);
    if (!this.img) return;
    b.setTransform(this.scale, 0, 0, this.scale, this.ox, this.oy);
    b.drawImage(this.img, 0, 0);
  }

  draw() {
    const c = this.ctx, v = this.index;
    this.drawImage();
    c.setTransform(1, 0, 0, 1, 0, 0);
    c.clearRect(0, 0, this.canvas.width, this.canvas.height);
    if (!this.img) return;
    const live = this.drag && this.drag.live && this.drag.hit ? this.drag : null;
    for (const [kind, pts0] of drawnSets(v)) {
      const pts = pts0.map((p, j) => (live && live.hit.kind === kind && live.hit.joint === j ? live.live : p));
      const colour = (j) => (kind === "ghost" ? COLORS.ghost : kind === "run" ? COLORS[S.run.status[v][j]] : COLORS.manual);
      c.lineWidth = 2;
      c.setLineDash(kind === "ghost" ? [4, 4] : []);
      for (const [a, b] of S.bones) {
        if (!pts[a] || !pts[b]) continue;
        const pa = this.toScreen(pts[a]), pb = this.toScreen(pts[b]);
        c.strokeStyle = kind === "ghost" ? "#ffffff88" : (kind === "run" ? colour(b) : COLORS.bone);
        c.beginPath(); c.moveTo(pa[0], pa[1]); c.lineTo(pb[0], pb[1]); c.stroke();
      }
      c.setLineDash([]);
      pts.forEach((p, j) => {
        if (!p) return;
        const [x, y] = this.toScreen(p);
        c.beginPath();
        c.arc(x, y, kind === "ghost" ? 5 : 4, 0, 2 * Math.PI);
        if (kind === "ghost") { c.strokeStyle = COLORS.ghost; c.lineWidth = 1.5; c.stroke(); }
        else { c.fillStyle = colour(j); c.fill(); c.strokeStyle = "#000"; c.lineWidth = 1; c.stroke(); }
        if (j === S.cursor[v] && PAGE === "label") {
          c.beginPath(); c.arc(x, y, 8, 0, 2 * Math.PI); c.strokeStyle = "#ffeb3b"; c.lineWidth = 1.5; c.stroke();
        }
        if (S.flags.some((f) => f.view === v && f.joint === j)) {
          c.beginPath(); c.arc(x, y, 10, 0, 2 * Math.PI); c.strokeStyle = COLORS.flag; c.lineWidth = 2.5; c.stroke();
        }
        if (kind === "manual" || j === S.cursor[v]) { // ghosts and run labels: only the current joint is named
          c.font = "11px sans-serif";
          c.fillStyle = kind === "ghost" ? "#ffeb3b" : "#fff";
          c.fillText(S.names[j], x + 6, y - 6);
        }
      });
    }
  }
}

// The point sets drawn in view v: [[kind, points]], points P x ([x, y] | null).
function drawnSets(v) {
  const out = [];
  if (PAGE === "review" && S.run && !hasManual(v)) {
    out.push(["run", S.run.W[v].map((p) => p)]);
  } else if (S.W) {
    out.push(["manual", S.W[v]]);
  }
  if (S.ghosts && S.ghosts[v] && (PAGE === "label" || hasManual(v))) out.push(["ghost", S.ghosts[v]]);
  return out;
}

function hasManual(v) { return S.W && S.W[v].some((p) => p !== null); }

// ----------------------------------------------------------------- editing
function setActive(v) {
  if (S.active === v) return;
  S.active = v;
  S.views.forEach((view, k) => view.el.classList.toggle("active", k === v));
  renderJoints();
}

function nextUnlabeled(v, from) {
  for (let k = 1; k <= S.P; k++) {
    const j = (from + k) % S.P;
    if (!S.W[v][j]) return j;
  }
  return (from + 1) % S.P;
}

function setPoint(v, j, p, how) {
  if (!S.W) return;
  S.undo.push(S.W.map((row) => row.slice()));
  let base = S.W[v];
  if (PAGE === "review" && !hasManual(v) && S.run) base = S.run.W[v]; // a correction keeps the rest of the run's view
  const row = base.slice();
  row[j] = p ? [Math.round(p[0] * 100) / 100, Math.round(p[1] * 100) / 100] : null;
  S.W[v] = row;
  if (how === "click" || how === "skip") S.cursor[v] = nextUnlabeled(v, j);
  redraw();
  save();
}

function acceptAllGhosts(v) {
  if (!S.ghosts || !S.ghosts[v]) return;
  const row = S.W[v].slice();
  let n = 0;
  S.ghosts[v].forEach((g, j) => { if (g && !row[j]) { row[j] = g; n++; } });
  if (!n) return;
  S.undo.push(S.W.map((r) => r.slice()));
  S.W[v] = row;
  redraw();
  save();
}

function save() {
  const body = () => ({ version: S.version, W: S.W });
  const frame = S.frame;
  S.saving = S.saving.then(async () => {
    if (frame !== S.frame) return;
    setStatus("saving...");
    try {
      const r = await api("PUT", "/api/frame/" + frame, body());
      S.version = r.version;
      if (!S.info.labeled.includes(frame)) S.info.labeled.push(frame);
      setStatus("saved frame " + frame);
      await suggest();
    } catch (e) {
      if (e.status === 409) {
        S.W = e.body.W; S.version = e.body.version;
        setStatus("this frame was changed in another tab: reloaded it; your last click was not saved", true);
        redraw();
      } else {
        setStatus("not saved: " + e.message, true);
      }
    }
  });
  return S.saving;
}

async function suggest() {
  const frame = S.frame;
  const r = await api("GET", "/api/suggest/" + frame);
  if (frame !== S.frame) return;
  S.ghosts = r.W;
  S.source = r.source; // per view: "prior", "detector", "run" or null
  S.flags = r.flags;
  const fl = document.getElementById("flags");
  fl.innerHTML = "";
  for (const f of r.flags) {
    const d = document.createElement("div");
    d.textContent = S.info.views[f.view] + ": " + f.message;
    fl.appendChild(d);
  }
  const p = r.prior;
  const byDetector = r.source.map((s, v) => (s === "detector" ? S.info.views[v] : null)).filter((n) => n);
  document.getElementById("prior").textContent =
    (p.state === "ready" ? p.message + "; it proposes the dashed ghost points" :
     p.state === "training" ? p.message + "..." :
     p.state === "failed" ? p.message :
     "shape prior: after " + p.min_frames + " frames labeled in every view (" + S.info.labeled.length + " so far)") +
    (byDetector.length ? ". " + byDetector.join(", ") + ": the run's detector proposes until 3 joints are clicked" : "") +
    (r.detector_error ? ". " + r.detector_error + "; the run's labels are proposed instead" : "");
  redraw();
}

function undo() {
  const prev = S.undo.pop();
  if (!prev) { setStatus("nothing to undo"); return; }
  S.W = prev;
  redraw();
  save();
}

// ----------------------------------------------------------------- frames
async function loadFrame(pos) {
  await S.saving;
  S.pos = Math.max(0, Math.min(S.frames.length - 1, pos));
  const frame = S.frames[S.pos];
  S.frame = frame;
  S.undo = [];
  S.ghosts = null;
  S.flags = [];
  const [data, imgs] = await Promise.all([
    api("GET", "/api/frame/" + frame),
    Promise.all(S.info.views.map((_, v) => loadImage(imageUrl(v, frame)))),
  ]);
  if (frame !== S.frame) return;
  S.W = data.W;
  S.version = data.version;
  S.run = data.run || null;
  imgs.forEach((img, v) => {
    const first = !S.views[v].img;
    S.views[v].img = img;
    if (first) S.views[v].fit();
  });
  S.cursor = S.W ? S.W.map((row, v) => nextUnlabeled(v, -1)) : S.cursor;
  document.getElementById("frameno").value = frame;
  document.getElementById("framepos").textContent = "(" + (S.pos + 1) + " of " + S.frames.length + ")";
  renderRows();
  redraw();
  setStatus(PAGE === "review" && S.run ? "frame " + frame + ": drag a wrong joint to correct it" : "frame " + frame);
  if (S.W) await suggest();
  document.body.dataset.frame = frame; // for tests: the frame shown
}

function redraw() {
  S.views.forEach((v) => v.draw());
  renderJoints();
  drawTimeline();
}

function renderJoints() {
  const ol = document.getElementById("joints");
  if (!ol || !S.W) return;
  ol.innerHTML = "";
  S.names.forEach((name, j) => {
    const li = document.createElement("li");
    li.className = j === S.cursor[S.active] ? "current" : "";
    const marks = S.W.map((row) => (row[j] ? "\u25cf" : "\u00b7")).join("");
    li.innerHTML = "<span></span><span class=marks></span>";
    li.firstChild.textContent = j + 1 + ". " + name;
    li.lastChild.textContent = marks;
    li.onclick = () => { S.cursor[S.active] = j; redraw(); };
    ol.appendChild(li);
  });
}

// ----------------------------------------------------------------- review: rows and timeline
function renderRows() {
  const box = document.getElementById("rows");
  if (!box || !S.review) return;
  box.innerHTML = "";
  const labeled = new Set(S.info.labeled);
  S.review.rows.forEach((r, k) => {
    const d = document.createElement("div");
    d.textContent = "#" + r.rank + " frame " + r.frame + "  " + r.views.map((v) => S.info.views[v]).join(",") +
      (r.residual === null ? "" : "  " + r.residual.toFixed(3));
    d.className = (r.frame === S.frame ? "current " : "") + (labeled.has(r.frame) ? "done" : "");
    d.onclick = () => loadFrame(k);
    box.appendChild(d);
  });
}

function drawTimeline() {
  const cv = document.getElementById("timeline");
  if (!cv || !S.review) return;
  const V = S.V, N = S.info.num_frames, rowH = 18;
  cv.width = cv.getBoundingClientRect().width || 240;
  cv.height = V * rowH;
  const c = cv.getContext("2d");
  c.fillStyle = "#111"; c.fillRect(0, 0, cv.width, cv.height);
  for (let v = 0; v < V; v++) {
    const unc = S.review.uncertainty[v], acc = S.review.accepted[v];
    const top = Math.max(1e-3, ...unc.filter((u) => u >= 0));
    for (let i = 0; i < N; i++) {
      const x = (i / N) * cv.width, w = Math.max(1, cv.width / N);
      const h = unc[i] < 0 ? rowH - 2 : Math.max(2, (rowH - 2) * Math.min(1, unc[i] / top));
      c.fillStyle = acc[i] ? COLORS.accepted : COLORS.rejected;
      c.fillRect(x, v * rowH + rowH - 1 - h, w, h);
    }
  }
  const x = ((S.frame + 0.5) / N) * cv.width;
  c.fillStyle = "#ffeb3b"; c.fillRect(x - 1, 0, 2, cv.height);
}

function jumpTo(frame) {
  if (!(frame >= 0 && frame < S.info.num_frames)) { setStatus("no frame " + frame, true); return; }
  let k = S.frames.indexOf(frame);
  if (k < 0) { S.frames.push(frame); S.frames.sort((a, b) => a - b); k = S.frames.indexOf(frame); }
  loadFrame(k);
}

// ----------------------------------------------------------------- skeleton editor
function openSkeleton() {
  const dlg = document.getElementById("skeleton");
  const sk = S.info.skeleton || { names: [], bones: [], pairs: [] };
  const nm = sk.names;
  dlg.querySelector("#sk-names").value = nm.join("\n");
  dlg.querySelector("#sk-bones").value = sk.bones.map(([a, b]) => nm[a] + " - " + nm[b]).join("\n");
  dlg.querySelector("#sk-pairs").value = sk.pairs.map(([a, b]) => nm[a] + " - " + nm[b]).join("\n");
  dlg.querySelector("#sk-error").textContent = "";
  dlg.showModal();
}

async function saveSkeleton() {
  const dlg = document.getElementById("skeleton");
  const lines = (id) => dlg.querySelector(id).value.split("\n").map((s) => s.trim()).filter((s) => s);
  const names = lines("#sk-names");
  const parse = (id) => lines(id).map((l) => {
    const [a, b] = l.split(/\s*-\s*|\s*,\s*/);
    const ia = names.indexOf(a), ib = names.indexOf(b);
    if (ia < 0 || ib < 0) throw new Error("unknown joint in '" + l + "'");
    return [ia, ib];
  });
  try {
    const body = { names, bones: parse("#sk-bones"), pairs: parse("#sk-pairs") };
    await api("PUT", "/api/skeleton", body);
    dlg.close();
    await start();
  } catch (e) {
    dlg.querySelector("#sk-error").textContent = e.message;
  }
}

// ----------------------------------------------------------------- keys and start
function onKey(e) {
  if (document.querySelector("dialog[open]") || e.target.tagName === "INPUT" || e.target.tagName === "TEXTAREA") return;
  const v = S.active;
  const k = e.key;
  if (k === "n" || k === "Tab") { S.cursor[v] = (S.cursor[v] + 1) % S.P; redraw(); }
  else if (k === "p") { S.cursor[v] = (S.cursor[v] + S.P - 1) % S.P; redraw(); }
  else if (k === "x") { setPoint(v, S.cursor[v], null, "skip"); }
  else if (k === "u" || (k === "z" && (e.ctrlKey || e.metaKey))) { undo(); }
  else if (k === "a") {
    const g = S.ghosts && S.ghosts[v] && S.ghosts[v][S.cursor[v]];
    if (g) setPoint(v, S.cursor[v], g, "click"); else setStatus("no suggestion for this joint");
  }
  else if (k === "A") { acceptAllGhosts(v); }
  else if (k === "c" && PAGE === "review" && S.run) {
    S.undo.push(S.W.map((r) => r.slice()));
    S.W[v] = S.run.W[v].slice();
    redraw(); save();
  }
  else if (k === "Enter" || k === "]") { loadFrame(S.pos + 1); }
  else if (k === "[") { loadFrame(S.pos - 1); }
  else if (k === "0") { S.views[v].fit(); redraw(); }
  else return;
  e.preventDefault();
}

async function start() {
  S.info = await api("GET", "/api/info");
  const sk = S.info.skeleton;
  if (!sk) {
    setStatus("define the skeleton to start labeling");
    openSkeleton();
    return;
  }
  S.names = sk.names; S.bones = sk.bones; S.pairs = sk.pairs;
  S.V = S.info.views.length; S.P = S.names.length;
  if (PAGE === "review") {
    try {
      S.review = await api("GET", "/api/review");
    } catch (e) { setStatus(e.message, true); return; }
    S.frames = S.review.rows.map((r) => r.frame);
    document.getElementById("command").textContent = S.review.command;
    if (!S.frames.length) S.frames = [0];
  } else {
    S.frames = S.info.selection.length ? S.info.selection.slice() : [...new Set([0, ...S.info.labeled])].sort((a, b) => a - b);
  }
  if (!S.views.length) { // the first start with a skeleton (on a new recording: after the editor saved it)
    const box = document.getElementById("views");
    S.info.views.forEach((name, v) => S.views.push(new View(box, v, name)));
    S.views[0].el.classList.add("active");
    const resize = () => { S.views.forEach((v) => v.resize()); redraw(); };
    window.addEventListener("resize", resize);
    resize();
    window.addEventListener("keydown", onKey);
  }
  const want = queryInt("frame");
  if (want !== null) jumpTo(want);
  else await loadFrame(0);
  S.views.forEach((v) => { v.fitted = false; v.resize(); });
  redraw();
}

function setup() {
  document.getElementById("next").onclick = () => loadFrame(S.pos + 1);
  document.getElementById("prev").onclick = () => loadFrame(S.pos - 1);
  document.getElementById("frameno").onchange = (e) => jumpTo(parseInt(e.target.value, 10));
  const skb = document.getElementById("edit-skeleton");
  if (skb) skb.onclick = openSkeleton;
  const dlg = document.getElementById("skeleton");
  dlg.querySelector("#sk-save").onclick = saveSkeleton;
  dlg.querySelector("#sk-cancel").onclick = () => dlg.close();
  const tl = document.getElementById("timeline");
  if (tl) tl.onclick = (e) => {
    const r = tl.getBoundingClientRect();
    jumpTo(Math.floor(((e.clientX - r.left) / r.width) * S.info.num_frames));
  };
  const copy = document.getElementById("copy");
  if (copy) copy.onclick = () => navigator.clipboard && navigator.clipboard.writeText(S.review.command);
  start().catch((e) => setStatus(e.message, true));
}

setup();
