// The labelling page: one recording's frames, its segments, keyboard editing, save.
// Segments are kept as the person shapes them (a split stays visible until saved); the server
// merges equal neighbours on save and decides which frames are the person's.
"use strict";

const $ = (id) => document.getElementById(id);
// One colour per symbol; the block symbols get their block's colour.
const COLOURS = {
  manipulation: {A: "#1f77b4", B: "#ff7f0e", C: "#2ca02c", D: "#d62728", E: "#9467bd",
    F: "#8c564b", G: "#17becf", H: "#e377c2", I: "#bcbd22", J: "#7f7f7f", _: "#b8b8b8",
    "#": "#111111"},
  blocks: {B: "#1f5fd6", R: "#d62728", Y: "#e0b000", G: "#2ca02c", P: "#ff69b4", _: "#b8b8b8"},
};

const st = {
  list: [], rec: null, task: null, segs: [], cur: 0, playing: null, dirty: false,
  undo: [], imgs: new Map(),
};

function message(text, isError) {
  const m = $("message");
  m.textContent = text;
  m.className = text ? (isError ? "error" : "") : "hidden";
}

async function api(path, opts) {
  const r = await fetch(path, opts);
  let body;
  try { body = await r.json(); } catch (e) { body = {error: `${r.status} ${r.statusText}`}; }
  if (!r.ok) throw new Error(body.error || `${r.status} ${r.statusText}`);
  return body;
}

function table() { return st.task ? st.rec.tasks[st.task] : null; }
function colour(sym) {
  const t = table();
  return (t && COLOURS[t.table][sym]) || "#666";
}
function meaning(sym) {
  const t = table();
  const e = t && t.symbols.find((s) => s.symbol === sym);
  return e ? e.meaning : "?";
}
function segAt(i) { return st.segs.findIndex((s) => s.start <= i && i < s.end); }
function setDirty(d) {
  st.dirty = d;
  $("dirty").textContent = d ? "unsaved changes" : "";
}

// ---- hash: which recording and frame, so a reload comes back to the same place ----------
function readHash() {
  const h = new URLSearchParams(location.hash.slice(1));
  return {rec: h.get("rec"), f: parseInt(h.get("f") || "0", 10) || 0};
}
function writeHash() {
  if (!st.rec) return;
  const h = new URLSearchParams({rec: st.rec.name, f: String(st.cur)});
  history.replaceState(null, "", "#" + h.toString());
}

// ---- loading -----------------------------------------------------------------------------
async function loadList() {
  const d = await api("/api/recordings");
  st.list = d.recordings;
  const sel = $("recording");
  sel.innerHTML = "";
  for (const r of st.list) {
    const o = document.createElement("option");
    o.value = r.name;
    o.textContent = `${r.name} (${r.labels})`;
    sel.appendChild(o);
  }
  if (!st.list.length) message(`no recordings (*.mcap) in ${d.folder}`, true);
}

async function loadRecording(name, frame) {
  stop();
  message("loading " + name + " ...");
  let v;
  try {
    v = await api("/api/recording?name=" + encodeURIComponent(name));
  } catch (e) {
    st.rec = null;
    st.segs = [];
    render();
    message(e.message, true);
    return;
  }
  st.rec = v;
  st.imgs = new Map();
  st.undo = [];
  st.task = v.task;
  st.segs = v.labels ? v.labels.segments.map((s) => ({...s}))
    : [{start: 0, end: v.frames, symbol: "_", by: "auto"}];
  st.cur = Math.max(0, Math.min(frame || 0, v.frames - 1));
  $("recording").value = name;
  const ts = $("task");
  ts.innerHTML = "";
  if (!v.task) ts.appendChild(new Option("choose the task", ""));
  for (const t of Object.keys(v.tasks)) ts.appendChild(new Option(t, t));
  ts.value = v.task || "";
  // The labels file fixes the task: its symbols are that task's table.
  ts.disabled = v.task_from === "labels file";
  $("task-from").textContent = v.task ? `(from the ${v.task_from})` : "";
  $("slider").max = String(v.frames - 1);
  setDirty(false);
  if (v.error) message(v.error, true);
  else if (v.note) message(v.note, false);
  else message("", false);
  render();
}

// ---- frames ------------------------------------------------------------------------------
function image(i) {
  let img = st.imgs.get(i);
  if (!img) {
    img = new Image();
    img.src = `/api/frame?name=${encodeURIComponent(st.rec.name)}&i=${i}` +
      `&v=${encodeURIComponent(st.rec.frame_version)}`;
    st.imgs.set(i, img);
  }
  return img;
}

function drawFrame() {
  const c = $("frame");
  const ctx = c.getContext("2d");
  if (!st.rec) { ctx.clearRect(0, 0, c.width, c.height); return; }
  const i = st.cur;
  const img = image(i);
  const draw = () => {
    if (st.cur !== i) return;
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(img, 0, 0, c.width, c.height);
    c.dataset.frame = String(i);
  };
  if (img.complete && img.naturalWidth) draw(); else img.onload = draw;
  for (let k = i + 1; k < Math.min(st.rec.frames, i + 20); k++) image(k);
}

// ---- rendering -----------------------------------------------------------------------------
function render() {
  const tl = $("timeline");
  for (const el of [...tl.querySelectorAll(".seg")]) el.remove();
  const tbody = document.querySelector("#legend tbody");
  tbody.innerHTML = "";
  if (!st.rec) { drawFrame(); return; }
  const n = st.rec.frames;
  for (const s of st.segs) {
    const d = document.createElement("div");
    d.className = "seg" + (s.by === "person" ? " person" : "");
    d.style.left = (100 * s.start / n) + "%";
    d.style.width = (100 * (s.end - s.start) / n) + "%";
    d.style.backgroundColor = colour(s.symbol);
    d.textContent = s.symbol;
    d.title = `[${s.start}, ${s.end}) ${s.symbol} ${meaning(s.symbol)}, by ${s.by}`;
    Object.assign(d.dataset, {start: s.start, end: s.end, symbol: s.symbol, by: s.by});
    tl.appendChild(d);
  }
  $("cursor").style.left = (100 * (st.cur + 0.5) / n) + "%";
  const t = table();
  const k = segAt(st.cur);
  const curSym = k >= 0 ? st.segs[k].symbol : null;
  if (t) {
    for (const e of t.symbols) {
      const tr = document.createElement("tr");
      if (e.symbol === curSym) tr.className = "current";
      const key = e.symbol === "_" ? "_ or -" : e.symbol === "#" ? "#" : e.symbol.toLowerCase();
      tr.innerHTML = `<td><span class="swatch"></span></td><td></td><td></td><td></td>`;
      tr.children[0].firstChild.style.backgroundColor = colour(e.symbol);
      tr.children[1].textContent = key;
      tr.children[2].textContent = e.symbol;
      tr.children[3].textContent = e.meaning;
      tbody.appendChild(tr);
    }
    $("task-desc").textContent = `${st.task}: ${t.description}; goal: ${t.goal}`;
  } else {
    $("task-desc").textContent = "choose the recording's task to see its symbols";
  }
  $("slider").value = String(st.cur);
  const secs = (Number(BigInt(st.rec.stamps_ns[st.cur]) - BigInt(st.rec.stamps_ns[0])) / 1e9);
  $("frame-info").textContent = `frame ${st.cur} / ${n - 1}, t = ${secs.toFixed(2)} s`;
  if (k >= 0) {
    const s = st.segs[k];
    $("seg-info").textContent =
      `segment [${s.start}, ${s.end}) ${s.symbol} (${meaning(s.symbol)}) by ${s.by}`;
  }
  drawFrame();
  writeHash();
}

// ---- navigation ----------------------------------------------------------------------------
function go(i) {
  if (!st.rec) return;
  st.cur = Math.max(0, Math.min(st.rec.frames - 1, i));
  render();
}
function stop() {
  if (st.playing) clearInterval(st.playing);
  st.playing = null;
  $("play").textContent = "play";
}
function togglePlay() {
  if (!st.rec) return;
  if (st.playing) { stop(); return; }
  if (st.cur >= st.rec.frames - 1) st.cur = 0;
  $("play").textContent = "pause";
  st.playing = setInterval(() => {
    if (st.cur >= st.rec.frames - 1) { stop(); return; }
    go(st.cur + 1);
  }, 1000 / (st.rec.fps || 10));
}

// ---- edits -----------------------------------------------------------------------------
function edit(fn) {
  const before = JSON.stringify(st.segs);
  const segs = st.segs.map((s) => ({...s}));
  const why = fn(segs);
  if (why) { message(why, false); return; }
  st.undo.push(before);
  st.segs = segs;
  setDirty(true);
  render();
}

function setSymbol(sym) {
  const t = table();
  if (!t) { message("choose the recording's task first", true); return; }
  if (!t.symbols.some((e) => e.symbol === sym)) {
    message(`${sym} is not a symbol of the ${st.task} table`, false);
    return;
  }
  edit((segs) => {
    const k = segAt(st.cur);
    if (segs[k].symbol === sym && segs[k].by === "person") return `already ${sym}`;
    segs[k].symbol = sym;
    segs[k].by = "person";
    return null;
  });
}

function split() {
  edit((segs) => {
    const k = segAt(st.cur);
    const s = segs[k];
    if (s.start === st.cur) return "a segment already starts at this frame";
    segs.splice(k, 1, {...s, end: st.cur}, {...s, start: st.cur, by: "person"});
    return null;
  });
}

// "[": the boundary goes to the current frame (the frame starts the right segment);
// "]": it goes after the current frame (the frame ends the left segment).
function moveBoundary(after) {
  edit((segs) => {
    if (segs.length < 2) return "no boundary to move: split first (s)";
    const target = st.cur + (after ? 1 : 0);
    let k = 1;
    for (let j = 2; j < segs.length; j++) {
      if (Math.abs(segs[j].start - target) < Math.abs(segs[k].start - target)) k = j;
    }
    const left = segs[k - 1], right = segs[k];
    const to = Math.max(left.start + 1, Math.min(right.end - 1, target));
    if (to === right.start) return "the boundary is already there";
    left.end = to;
    right.start = to;
    left.by = "person";
    right.by = "person";
    return null;
  });
}

function undo() {
  if (!st.undo.length) { message("nothing to undo", false); return; }
  st.segs = JSON.parse(st.undo.pop());
  setDirty(true);
  render();
}

async function save() {
  if (!st.rec) return;
  if (!st.task) { message("choose the recording's task before saving", true); return; }
  const labels = {
    format: "sil-labels", version: 1, recording: st.rec.name, task: st.task,
    frames: st.rec.frames, frame_stamps_ns: st.rec.stamps_ns,
    segments: st.segs.map((s) => ({start: s.start, end: s.end, symbol: s.symbol, by: s.by})),
  };
  try {
    const r = await api("/api/labels?name=" + encodeURIComponent(st.rec.name), {
      method: "POST", headers: {"Content-Type": "application/json"},
      body: JSON.stringify({labels, base_revision: st.rec.revision}),
    });
    st.rec.revision = r.revision;
    st.rec.labels = r.labels;
    st.segs = r.labels.segments.map((s) => ({...s}));
    $("task").disabled = true;
    st.rec.task_from = "labels file";
    setDirty(false);
    message(`saved ${r.file}: ${r.person_frames} of ${st.rec.frames} frames by person`, false);
    const item = st.list.find((x) => x.name === st.rec.name);
    if (item) item.labels = r.person_frames ? "person" : "auto";
    render();
  } catch (e) {
    message("not saved: " + e.message, true);
  }
}

// ---- wiring ------------------------------------------------------------------------------
function onKey(e) {
  if (!st.rec) return;
  if (e.target.tagName === "SELECT" && !(e.ctrlKey || e.metaKey)) return;
  const k = e.key;
  const ctrl = e.ctrlKey || e.metaKey;
  let done = true;
  if (ctrl && (k === "s" || k === "S")) save();
  else if (ctrl && (k === "z" || k === "Z")) undo();
  else if (ctrl || e.altKey) done = false;
  else if (k === " ") togglePlay();
  else if (k === "ArrowRight") go(st.cur + (e.shiftKey ? 10 : 1));
  else if (k === "ArrowLeft") go(st.cur - (e.shiftKey ? 10 : 1));
  else if (k === "Home") go(0);
  else if (k === "End") go(st.rec.frames - 1);
  else if (k === "[") moveBoundary(false);
  else if (k === "]") moveBoundary(true);
  else if (k === "s") split();
  else if (k === "_" || k === "-") setSymbol("_");
  else if (k === "#") setSymbol("#");
  else if (k.length === 1 && /[a-z]/i.test(k)) setSymbol(k.toUpperCase());
  else done = false;
  if (done) { e.preventDefault(); e.stopPropagation(); }
}

window.addEventListener("keydown", onKey, true);
window.addEventListener("beforeunload", (e) => { if (st.dirty) e.preventDefault(); });
$("play").addEventListener("click", (e) => { togglePlay(); e.target.blur(); });
$("save").addEventListener("click", (e) => { save(); e.target.blur(); });
$("undo").addEventListener("click", (e) => { undo(); e.target.blur(); });
$("slider").addEventListener("input", (e) => go(parseInt(e.target.value, 10)));
$("timeline").addEventListener("click", (e) => {
  if (!st.rec) return;
  const r = $("timeline").getBoundingClientRect();
  go(Math.floor((e.clientX - r.left) / r.width * st.rec.frames));
});
$("recording").addEventListener("change", (e) => {
  if (st.dirty && !confirm("Unsaved changes will be lost. Open another recording?")) {
    e.target.value = st.rec.name;
    return;
  }
  e.target.blur();
  loadRecording(e.target.value, 0);
});
$("task").addEventListener("change", (e) => {
  const t = st.rec.tasks[e.target.value];
  const bad = t && st.segs.find((s) => !t.symbols.some((x) => x.symbol === s.symbol));
  if (bad) {
    message(`${bad.symbol} is not a symbol of ${e.target.value}: change that segment first`,
      true);
    e.target.value = st.task || "";
  } else {
    st.task = e.target.value || null;
    setDirty(true);
  }
  e.target.blur();
  render();
});

(async () => {
  try {
    await loadList();
  } catch (e) {
    message(e.message, true);
    return;
  }
  const h = readHash();
  const name = h.rec && st.list.some((r) => r.name === h.rec) ? h.rec
    : (st.list.length ? st.list[0].name : null);
  if (name) await loadRecording(name, h.f);
  document.body.dataset.ready = "1";
})();
