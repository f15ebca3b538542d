// The tutor page: ask for a letter, watch the arm write it, send the child's letter as a correction.
import { Gateway, requestId } from "/static/common.js";

const $ = (id) => document.getElementById(id);
const MM_PER_PX = 0.125; // the child's canvas: 480 x 360 px = 60 x 45 mm
const state = {
  hello: null,
  letters: new Map(), // request_id -> {letter, ink: [[x, y]...] per stroke, row}
  current: null, // request_id of the letter on the robot's sheet
  strokes: [], // the child's strokes: {pointer_type, t_ms, x_px, y_px, pressure}
  drawing: null,
  versions: {}, // char -> newest model version seen
  metrics: { askedAt: {}, letterAt: {}, firstPenAt: {}, firstInkAt: {}, inkPoints: {}, written: {}, answers: {}, models: [], errors: [] },
  rows: [],
  sessionId: `tablet-${Date.now().toString(36)}`,
};
window.tablet = state;

const gw = new Gateway(onMessage, onStatus);
state.gateway = gw;

function onStatus(kind, text) {
  $("conn").textContent = kind;
  $("conn").className = kind;
  if (text) say(text);
  else if (kind === "connected") say("");
}

function say(text) {
  $("message").textContent = text;
}

// ---- asking ----

function buildDeforms(kinds) {
  const box = $("deforms");
  box.replaceChildren();
  for (const d of kinds) {
    const row = document.createElement("div");
    row.className = "deform";
    row.innerHTML = `<input type="checkbox" id="on-${d.kind}"><label for="on-${d.kind}">${d.kind}</label>
      <input type="range" id="amt-${d.kind}" min="${d.min}" max="${d.max}" step="0.05" value="${d.max * 0.6}">
      <span id="val-${d.kind}">${(d.max * 0.6).toFixed(2)}</span>`;
    box.append(row);
    const slider = row.querySelector("input[type=range]");
    slider.oninput = () => {
      $(`val-${d.kind}`).textContent = Number(slider.value).toFixed(2);
      $(`on-${d.kind}`).checked = true;
    };
  }
}

function askedDeforms() {
  const out = [];
  for (const d of state.hello?.deformities || []) {
    if ($(`on-${d.kind}`).checked) out.push({ kind: d.kind, amount: Number($(`amt-${d.kind}`).value) });
  }
  return out;
}

$("ask").onclick = () => {
  const char = $("char").value;
  if ([...char].length !== 1 || char.trim() === "") {
    say("Type one letter to ask for.");
    return;
  }
  const seed = $("seed").value === "" ? null : Number($("seed").value);
  const msg = { schema: "quill.tablet.Ask", request_id: requestId(), char, deform: askedDeforms(), seed, write: $("write").checked };
  state.metrics.askedAt[msg.request_id] = performance.now();
  if (!gw.send(msg)) {
    say("Not connected to the gateway; wait for it to reconnect and ask again.");
    return;
  }
  const label = msg.deform.length ? `${char} (${msg.deform.map((d) => `${d.kind} ${d.amount}`).join(", ")})` : `${char} (natural)`;
  const row = addRow(label);
  state.letters.set(msg.request_id, { letter: null, ink: [], row, pen: [] });
  state.current = msg.request_id;
  clearRobot();
  $("robot-status").textContent = `asking for ${label}…`;
};

// ---- the robot's sheet ----

const robot = $("robot").getContext("2d");
const force = $("force").getContext("2d");
let view = { x0: 0, y0: 0, scale: 4 };

function clearRobot() {
  robot.clearRect(0, 0, robot.canvas.width, robot.canvas.height);
  force.clearRect(0, 0, force.canvas.width, force.canvas.height);
}

function setView(letter) {
  const xs = letter.trajectory.strokes.flatMap((s) => s.x);
  const ys = letter.trajectory.strokes.flatMap((s) => s.y);
  const w = Math.max(...xs) - Math.min(...xs);
  const h = Math.max(...ys) - Math.min(...ys);
  const size = Math.max(w, h, 1);
  const margin = 0.35 * size;
  const [ox, oy] = letter.origin_mm;
  const scale = Math.min(robot.canvas.width / (w + 2 * margin), robot.canvas.height / (h + 2 * margin));
  view = { x0: ox - margin, y0: oy - margin, scale, h: robot.canvas.height };
}

const toPx = (x, y) => [(x - view.x0) * view.scale, view.h - (y - view.y0) * view.scale];

function drawInk(entry, ink) {
  const stroke = (entry.ink[ink.stroke] ||= []);
  robot.strokeStyle = "#0b6e4f";
  robot.lineWidth = 2.2;
  robot.lineCap = "round";
  robot.beginPath();
  let [px, py] = stroke.length ? toPx(...stroke[stroke.length - 1]) : toPx(ink.x[0], ink.y[0]);
  robot.moveTo(px, py);
  for (let i = 0; i < ink.x.length; i++) {
    stroke.push([ink.x[i], ink.y[i]]);
    [px, py] = toPx(ink.x[i], ink.y[i]);
    robot.lineTo(px, py);
  }
  robot.stroke();
}

function drawPen(entry, pen) {
  entry.pen.push(pen);
  $("pen").textContent = `pen ${pen.inking ? "down" : "up"} · ${pen.force_n.toFixed(2)} N · z ${pen.z_mm.toFixed(1)} mm`;
  const w = force.canvas.width;
  const h = force.canvas.height;
  const tmax = Math.max(entry.pen[entry.pen.length - 1].t, 1);
  force.clearRect(0, 0, w, h);
  force.strokeStyle = "#999";
  force.beginPath();
  force.moveTo(0, h - (2 / 5) * h);
  force.lineTo(w, h - (2 / 5) * h); // the 2 N target
  force.stroke();
  force.strokeStyle = "#c44";
  force.lineWidth = 1;
  force.beginPath();
  entry.pen.forEach((p, i) => {
    const x = (p.t / tmax) * w;
    const y = h - Math.min(p.force_n / 5, 1) * h;
    if (i === 0) force.moveTo(x, y);
    else force.lineTo(x, y);
  });
  force.stroke();
}

// ---- messages from the gateway ----

function onMessage(msg) {
  const rid = msg.request_id;
  const entry = rid ? state.letters.get(rid) : null;
  switch (msg.schema) {
    case "quill.tablet.Hello":
      state.hello = msg;
      if (!$("deforms").children.length) buildDeforms(msg.deformities);
      for (const m of msg.models) state.versions[m.char] = m.version;
      $("models").textContent = msg.models.length
        ? `models: ${msg.models.map((m) => `${m.char} v${m.version}`).join(", ")}`
        : "no models held yet (is the synthesizer up?)";
      showVersion();
      break;
    case "quill.tablet.Letter":
      state.metrics.letterAt[rid] = performance.now();
      if (!entry) break;
      entry.letter = msg;
      entry.row.model.textContent = `v${msg.model_version}`;
      state.versions[msg.char] = Math.max(state.versions[msg.char] || 0, msg.model_version);
      showVersion();
      if (state.current === rid) setView(msg);
      $("robot-status").textContent = msg.writing ? `writing ${msg.char} (model v${msg.model_version})…` : "";
      if (!msg.writing) gw.done(rid);
      break;
    case "quill.tablet.Ink":
      if (!entry) break;
      if (!(rid in state.metrics.firstInkAt)) state.metrics.firstInkAt[rid] = performance.now();
      state.metrics.inkPoints[rid] = (state.metrics.inkPoints[rid] || 0) + msg.x.length;
      if (state.current === rid) drawInk(entry, msg);
      break;
    case "quill.tablet.Pen":
      if (rid && !(rid in state.metrics.firstPenAt)) state.metrics.firstPenAt[rid] = performance.now();
      if (entry && state.current === rid) drawPen(entry, msg);
      break;
    case "quill.tablet.Written":
      gw.done(rid);
      state.metrics.written[rid] = msg;
      if (!entry) break;
      entry.row.written.textContent = msg.ok ? `ok (${msg.ink_points} ink points, ${msg.duration_s.toFixed(1)} s)` : `fault: ${msg.fault}`;
      $("robot-status").textContent = msg.ok ? `wrote ${msg.char}` : `fault ${msg.fault}: ${msg.fault_detail}`;
      break;
    case "quill.tablet.Answer": {
      gw.done(rid);
      state.metrics.answers[rid] = msg;
      const a = $("answer");
      if (msg.accepted) {
        a.className = "accepted";
        a.textContent = `Learner: ${msg.status} (${msg.n_demos} demonstrations of ${msg.char}; serving v${msg.current_version}${msg.retrain_queued ? `, v${msg.current_version + 1} coming` : ""})`;
        state.strokes = []; // sent: the drawing stays on the sheet until the next stroke
        state.sentShown = true;
      } else {
        a.className = "refused";
        a.textContent = `Learner refused it (${msg.code}): ${msg.reason}`;
      }
      const row = state.rows[state.rows.length - 1];
      if (row) row.corrected.textContent = msg.accepted ? `${msg.status}, ${msg.n_points} points` : `refused: ${msg.code}`;
      break;
    }
    case "quill.tablet.Model": {
      state.metrics.models.push({ ...msg, at: performance.now() });
      const old = state.versions[msg.char] || 0;
      state.versions[msg.char] = Math.max(old, msg.version);
      $("newversion").textContent = `new model: ${msg.char} v${msg.version} (${msg.hash.slice(0, 8)})`;
      showVersion();
      const row = [...state.rows].reverse().find((r) => r.char === msg.char);
      if (row) row.versions.textContent = `v${msg.version}`;
      break;
    }
    case "quill.tablet.Error":
      if (rid) gw.done(rid);
      state.metrics.errors.push(msg);
      say(`${msg.message} [${msg.code}]`);
      if (entry) entry.row.written.textContent = `error: ${msg.code}`;
      break;
  }
}

function showVersion() {
  const c = $("char").value;
  $("version").textContent = state.versions[c] ? `${c} v${state.versions[c]}` : "–";
}
$("char").oninput = showVersion;

function addRow(asked) {
  const tr = document.createElement("tr");
  const cells = {};
  tr.innerHTML = `<td>${state.rows.length + 1}</td>`;
  for (const name of ["asked", "model", "written", "corrected", "versions"]) {
    const td = document.createElement("td");
    cells[name] = td;
    tr.append(td);
  }
  cells.asked.textContent = asked;
  $("session").append(tr);
  const row = { ...cells, char: $("char").value };
  state.rows.push(row);
  return row;
}

// ---- the child's canvas (Pointer Events) ----

const child = $("child");
const pen = child.getContext("2d");

function clearChild() {
  state.strokes = [];
  pen.clearRect(0, 0, child.width, child.height);
}
$("clear").onclick = () => {
  clearChild();
  say("");
};

function addPoint(stroke, ev) {
  const r = stroke.rect;
  const x = ((ev.clientX - r.left) * child.width) / r.width;
  const y = ((ev.clientY - r.top) * child.height) / r.height;
  const last = stroke.x_px.length - 1;
  stroke.t_ms.push(ev.timeStamp);
  stroke.x_px.push(x);
  stroke.y_px.push(y);
  stroke.pressure.push(ev.pressure ?? 0.5);
  if (last >= 0 && stroke.x_px.length < 5000) {
    pen.beginPath();
    pen.moveTo(stroke.x_px[last], stroke.y_px[last]);
    pen.lineTo(x, y);
    pen.stroke();
  }
}

child.addEventListener("pointerdown", (ev) => {
  ev.preventDefault();
  if (state.sentShown) {
    clearChild();
    state.sentShown = false;
  }
  try {
    child.setPointerCapture(ev.pointerId);
  } catch {
    // a pointer the browser does not track (a synthesized event): no capture needed
  }
  pen.strokeStyle = "#1d3557";
  pen.lineWidth = 2.5;
  pen.lineCap = "round";
  state.drawing = { pointer_type: ev.pointerType || "", t_ms: [], x_px: [], y_px: [], pressure: [] };
  Object.defineProperty(state.drawing, "rect", { value: child.getBoundingClientRect() }); // not sent
  addPoint(state.drawing, ev);
});
child.addEventListener("pointermove", (ev) => {
  if (!state.drawing) return;
  const events = ev.getCoalescedEvents ? ev.getCoalescedEvents() : [];
  for (const e of events.length ? events : [ev]) addPoint(state.drawing, e);
});
const endStroke = (ev) => {
  if (!state.drawing) return;
  addPoint(state.drawing, ev);
  if (state.drawing.x_px.length >= 2) state.strokes.push(state.drawing);
  state.drawing = null;
};
child.addEventListener("pointerup", endStroke);
child.addEventListener("pointercancel", endStroke);

$("send").onclick = () => {
  const char = $("char").value;
  if (!state.strokes.length) {
    say("Nothing to send: draw the letter on the sheet first.");
    return;
  }
  if ([...char].length !== 1) {
    say("Type the letter this correction is of.");
    return;
  }
  const msg = {
    schema: "quill.tablet.Correction",
    request_id: requestId(),
    char,
    strokes: state.strokes,
    mm_per_px: MM_PER_PX,
    canvas_px: [child.width, child.height],
    writer: $("writer").value || "child",
    session: state.sessionId,
    device: navigator.userAgent.slice(0, 200),
    asked_request_id: state.current || "",
  };
  if (!gw.send(msg)) {
    say("Not connected to the gateway; the correction was not sent.");
    return;
  }
  say("");
  $("answer").className = "";
  $("answer").textContent = "sent; waiting for the learner…";
};
