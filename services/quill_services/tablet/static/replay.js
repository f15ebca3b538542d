// The replay page: a recording's letters, ink, corrections and events, in real time.
import { apiUrl } from "/static/common.js";

const $ = (id) => document.getElementById(id);
const sheet = $("sheet").getContext("2d");
const force = $("force").getContext("2d");
const S = {
  rec: null, // {name, messages: [[t, topic, data]...]}
  duration: 0,
  index: 0, // next message to show
  position: 0, // s into the recording
  playing: false,
  wallStart: 0,
  posStart: 0,
  speed: 1,
  view: null,
  lastInk: new Map(), // "request_id/stroke" -> [x, y]
  pen: [],
  letters: {}, // write request_id -> {first, last (recorded s), shownFirst, shownLast (wall ms)}
  stats: null,
};
window.replay = S;

function say(text) {
  $("message").textContent = text;
}

async function refresh() {
  const res = await fetch(apiUrl("/api/recordings"));
  if (!res.ok) {
    say(`cannot list recordings (${res.status})`);
    return;
  }
  const doc = await res.json();
  const sel = $("files");
  sel.replaceChildren();
  for (const r of doc.recordings) {
    const opt = document.createElement("option");
    opt.value = r.name;
    opt.textContent = `${r.name} · ${r.duration_s.toFixed(1)} s · ${r.messages} msgs${r.problem ? ` · ${r.problem}` : ""}`;
    sel.append(opt);
  }
  $("info").textContent = doc.recordings.length ? `${doc.recordings.length} in ${doc.folder}` : `no recordings in ${doc.folder}`;
}

async function load(name) {
  pause();
  say("");
  const res = await fetch(apiUrl(`/api/recordings/${encodeURIComponent(name)}`));
  const doc = await res.json();
  if (!res.ok) {
    say(doc.error || `cannot read ${name}`);
    return;
  }
  S.rec = doc;
  const msgs = doc.messages;
  S.duration = msgs.length ? msgs[msgs.length - 1][0] : 0;
  S.letters = {};
  const pts = [];
  const robot = {}; // write request_id -> ink duration in the robot's own time (its result)
  for (const [, topic, d] of msgs) {
    if (topic === "quill/controller/result" && d.ink?.length) {
      robot[d.request_id] = Math.max(...d.ink.map((s) => s.t[s.t.length - 1])) - Math.min(...d.ink.map((s) => s.t[0]));
    }
  }
  for (const [t, topic, d] of msgs) {
    if (topic === "quill/controller/ink") {
      const L = (S.letters[d.request_id] ||= { first: t, last: t, robot_s: robot[d.request_id] ?? null });
      L.last = t;
      for (let i = 0; i < d.x.length; i++) pts.push([d.x[i], d.y[i]]);
    }
  }
  fitView(pts);
  $("info").textContent = `${name}: ${msgs.length} messages, ${S.duration.toFixed(2)} s, ${Object.keys(S.letters).length} letters${doc.truncated ? " (truncated)" : ""}`;
  seek(0);
  document.body.dataset.loaded = name;
}

function fitView(pts) {
  const c = sheet.canvas;
  if (!pts.length) {
    S.view = { x0: 0, y0: 0, scale: 3, h: c.height };
    return;
  }
  const xs = pts.map((p) => p[0]);
  const ys = pts.map((p) => p[1]);
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  const m = 0.1 * Math.max(x1 - x0, y1 - y0, 10);
  const scale = Math.min(c.width / (x1 - x0 + 2 * m), c.height / (y1 - y0 + 2 * m));
  S.view = { x0: x0 - m, y0: y0 - m, scale, h: c.height };
}

const toPx = (x, y) => [(x - S.view.x0) * S.view.scale, S.view.h - (y - S.view.y0) * S.view.scale];

function reset() {
  sheet.clearRect(0, 0, sheet.canvas.width, sheet.canvas.height);
  force.clearRect(0, 0, force.canvas.width, force.canvas.height);
  $("events").textContent = "";
  S.lastInk.clear();
  S.pen = [];
  S.index = 0;
}

function show(msg, live) {
  const [t, topic, d] = msg;
  if (topic === "quill/controller/ink") {
    const key = `${d.request_id}/${d.stroke}`;
    sheet.strokeStyle = "#0b6e4f";
    sheet.lineWidth = 2;
    sheet.lineCap = "round";
    sheet.beginPath();
    let prev = S.lastInk.get(key) || [d.x[0], d.y[0]];
    sheet.moveTo(...toPx(...prev));
    for (let i = 0; i < d.x.length; i++) {
      prev = [d.x[i], d.y[i]];
      sheet.lineTo(...toPx(...prev));
    }
    sheet.stroke();
    S.lastInk.set(key, prev);
    const L = S.letters[d.request_id];
    if (live && L) {
      const now = performance.now();
      if (t === L.first) L.shownFirst = now;
      if (t === L.last) L.shownLast = now;
    }
  } else if (topic === "quill/controller/pen") {
    S.pen.push([t, d.force_n]);
  } else if (topic === "quill/controller/write") {
    log(t, `write ${d.trajectory?.char ?? "?"} (${d.request_id?.slice(0, 8) ?? ""})`);
  } else if (topic === "quill/controller/result") {
    log(t, `written ${d.char}: ${d.ok ? "ok" : d.fault} in ${Number(d.duration_s).toFixed(2)} s`);
  } else if (topic.startsWith("quill/demo/")) {
    log(t, `correction of ${d.char} from ${d.source}`);
  } else if (topic.startsWith("quill/model/")) {
    log(t, `model ${d.char} v${d.version}`);
  } else if (topic.startsWith("quill/events/")) {
    const what = d.request?.char ?? d.request?.trajectory?.char ?? d.char ?? "";
    const how = d.ok === false ? ` refused: ${d.error?.code ?? ""}` : "";
    log(t, `${topic.slice(13)} ${what}${how}`);
  }
}

function log(t, text) {
  const ev = $("events");
  ev.textContent += `${t.toFixed(2).padStart(8)}  ${text}\n`;
  ev.scrollTop = ev.scrollHeight;
}

function drawForce() {
  const w = force.canvas.width;
  const h = force.canvas.height;
  force.clearRect(0, 0, w, h);
  force.strokeStyle = "#c44";
  force.beginPath();
  const d = Math.max(S.duration, 1e-3);
  S.pen.forEach(([t, f], i) => {
    const x = (t / d) * w;
    const y = h - Math.min(f / 5, 1) * h;
    if (i === 0) force.moveTo(x, y);
    else force.lineTo(x, y);
  });
  force.stroke();
}

function advance(to, live) {
  const msgs = S.rec.messages;
  while (S.index < msgs.length && msgs[S.index][0] <= to) show(msgs[S.index++], live);
  S.position = to;
  $("clock").textContent = `${to.toFixed(2)} / ${S.duration.toFixed(2)} s`;
  $("timeline").value = S.duration ? Math.round((1000 * to) / S.duration) : 0;
  drawForce();
}

function seek(to) {
  reset();
  advance(Math.max(0, Math.min(to, S.duration)), false);
}

function frame() {
  if (!S.playing) return;
  const to = S.posStart + ((performance.now() - S.wallStart) / 1000) * S.speed;
  advance(Math.min(to, S.duration), true);
  if (to >= S.duration) {
    S.playing = false;
    finish();
    return;
  }
  setTimeout(frame, 4); // finer than animation frames: ink is drawn within ~4 ms of its time
}

function finish() {
  const rows = Object.entries(S.letters)
    .filter(([, L]) => L.shownFirst !== undefined && L.shownLast !== undefined && L.last > L.first)
    .map(([id, L]) => {
      const recorded = L.last - L.first;
      const replayed = ((L.shownLast - L.shownFirst) / 1000) * S.speed;
      const real = L.robot_s ?? recorded;
      return {
        id,
        robot_s: L.robot_s,
        recorded_s: recorded,
        replayed_s: replayed,
        error_share: Math.abs(replayed - real) / real, // against the robot's own time
        recorded_error_share: Math.abs(replayed - recorded) / recorded,
      };
    });
  S.stats = { speed: S.speed, wall_s: (performance.now() - S.wallStart) / 1000, duration_s: S.duration, letters: rows };
  document.body.dataset.finished = "1";
}

function play() {
  if (!S.rec) return;
  if (S.position >= S.duration) seek(0);
  S.speed = Number($("speed").value);
  S.playing = true;
  S.wallStart = performance.now();
  S.posStart = S.position;
  delete document.body.dataset.finished;
  setTimeout(frame, 0);
}

function pause() {
  S.playing = false;
}

$("refresh").onclick = refresh;
$("files").onchange = () => load($("files").value);
$("play").onclick = play;
$("pause").onclick = pause;
$("speed").onchange = () => {
  if (S.playing) {
    S.posStart = S.position;
    S.wallStart = performance.now();
  }
  S.speed = Number($("speed").value);
};
$("timeline").oninput = () => {
  const to = (Number($("timeline").value) / 1000) * S.duration;
  seek(to);
  if (S.playing) {
    S.posStart = to;
    S.wallStart = performance.now();
  }
};
window.replay.load = load;
window.replay.play = play;
window.replay.seek = seek;
refresh();
