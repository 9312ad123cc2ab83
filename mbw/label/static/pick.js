// mbw label, "Pick frames": the suggested frames as cards; click to drop or add.
"use strict";

const pick = { info: null, suggested: [], selection: [], labeled: new Set() };

function cards() {
  const all = new Set([...pick.suggested, ...pick.selection, ...pick.labeled]);
  return [...all].sort((a, b) => a - b);
}

function render() {
  const grid = document.getElementById("grid");
  grid.innerHTML = "";
  const sel = new Set(pick.selection);
  for (const f of cards()) {
    const card = document.createElement("div");
    card.className = "card" + (sel.has(f) ? " selected" : "") + (pick.labeled.has(f) ? " labeled" : "");
    card.dataset.frame = f;
    const imgs = document.createElement("div");
    imgs.className = "imgs";
    pick.info.views.forEach((_, v) => {
      const img = document.createElement("img");
      img.src = imageUrl(v, f, 160);
      img.alt = "frame " + f + " view " + v;
      imgs.appendChild(img);
    });
    const num = document.createElement("div");
    num.className = "num";
    num.textContent = "frame " + f + (sel.has(f) ? "" : pick.labeled.has(f) ? " (labeled, not picked)" : " (dropped)");
    card.append(imgs, num);
    card.onclick = () => toggle(f);
    grid.appendChild(card);
  }
  const n = pick.info.num_frames;
  document.getElementById("summary").textContent =
    pick.selection.length + " of " + n + " frames picked (" + (100 * pick.selection.length / n).toFixed(1) + "%), " +
    pick.labeled.size + " labeled";
}

async function save(frames) {
  try {
    const r = await api("PUT", "/api/selection", { frames });
    pick.selection = r.selection;
    setStatus("selection saved");
  } catch (e) { setStatus(e.message, true); }
  render();
}

function toggle(f) {
  const s = new Set(pick.selection);
  if (s.has(f)) s.delete(f); else s.add(f);
  save([...s]);
}

async function poll() {
  const r = await api("GET", "/api/pick");
  pick.labeled = new Set(r.labeled);
  if (r.state === "running" || r.state === "idle") {
    setStatus("picking frames: read " + r.done + " of " + (r.total || "?") + " frames...");
    setTimeout(poll, 400);
    return;
  }
  if (r.state === "failed") { setStatus(r.error, true); return; }
  pick.suggested = r.frames;
  pick.selection = r.selection === null ? [...new Set([...r.frames, ...r.labeled])].sort((a, b) => a - b) : r.selection;
  setStatus(r.selection === null ? "suggested " + r.frames.length + " frames (not saved yet: click a card or Label)" :
            "selection loaded");
  render();
}

async function main() {
  pick.info = await api("GET", "/api/info");
  const scrub = document.getElementById("scrub");
  const num = document.getElementById("addnum");
  const preview = document.getElementById("preview");
  scrub.max = pick.info.num_frames - 1;
  num.max = pick.info.num_frames - 1;
  const show = (f) => { num.value = f; preview.src = imageUrl(0, f, 240); };
  scrub.oninput = () => show(parseInt(scrub.value, 10));
  num.onchange = () => { scrub.value = num.value; show(parseInt(num.value, 10)); };
  show(0);
  document.getElementById("add").onclick = () => {
    const f = parseInt(num.value, 10);
    if (!(f >= 0 && f < pick.info.num_frames)) { setStatus("no frame " + num.value, true); return; }
    save([...new Set([...pick.selection, f])]);
  };
  document.getElementById("go").onclick = async () => {
    await save(pick.selection);
    location.href = "label";
  };
  await poll();
}

main().catch((e) => setStatus(e.message, true));
