// The study page: one participant id per browser, the items in the order the gateway gives
// for that id, each sample's motion played while the pointer (or a finger) is on it.
// No skipping (Next needs a pick and a confidence), no going back (the gateway refuses an
// answer that is not the participant's next one; a reload resumes at the next item).

const BASE = new URL(".", location.href);
const PID_KEY = "quill-study-participant";
const PID_RE = /^[A-Za-z0-9-]{8,64}$/;

const $ = (sel) => document.querySelector(sel);

function participantId() {
  let id = localStorage.getItem(PID_KEY);
  if (!id || !PID_RE.test(id)) {
    const bytes = crypto.getRandomValues(new Uint8Array(16));
    id = Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
    localStorage.setItem(PID_KEY, id);
  }
  return id;
}

async function call(path, body) {
  const init = body === undefined ? {} : {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  };
  const res = await fetch(new URL("api/" + path, BASE), init);
  const data = await res.json().catch(() => ({ error: "bad_reply", message: res.statusText }));
  if (!res.ok) {
    const err = new Error(data.message || res.statusText);
    err.code = data.error;
    err.status = res.status;
    throw err;
  }
  return data;
}

function say(text) {
  $("#message").textContent = text || "";
}

function show(name) {
  for (const id of ["loading", "intro", "item", "done"]) $("#" + id).hidden = id !== name;
  $("#app").dataset.state = name;
}

// ---- one sample: a canvas that plays the motion in real time -------------------------------

class Player {
  constructor(option, canvas) {
    this.canvas = canvas;
    this.strokes = option.strokes;
    this.end = Math.max(...this.strokes.map((s) => s.t[s.t.length - 1]));
    this.total = this.strokes.reduce((n, s) => n + s.t.length, 0);
    const xs = this.strokes.flatMap((s) => s.x);
    const ys = this.strokes.flatMap((s) => s.y);
    this.box = [Math.min(...xs), Math.min(...ys), Math.max(...xs), Math.max(...ys)];
    this.frame = 0;
    this.plays = 0;
    this.fit();
    this.idle();
  }

  fit() {
    const ratio = window.devicePixelRatio || 1;
    const size = this.canvas.clientWidth || 200;
    this.canvas.width = Math.round(size * ratio);
    this.canvas.height = Math.round(size * ratio);
    const [x0, y0, x1, y1] = this.box;
    const pad = 0.12 * this.canvas.width;
    const span = Math.max(x1 - x0, y1 - y0, 1e-6);
    this.k = (this.canvas.width - 2 * pad) / span;
    this.ox = pad + ((this.canvas.width - 2 * pad) - (x1 - x0) * this.k) / 2 - x0 * this.k;
    this.oy = pad + ((this.canvas.height - 2 * pad) - (y1 - y0) * this.k) / 2 + y1 * this.k;
    this.lw = Math.max(2, 0.012 * this.canvas.width);
  }

  px(x, y) {
    return [this.ox + x * this.k, this.oy - y * this.k]; // y up in mm, down on screen
  }

  idle() {
    const g = this.canvas.getContext("2d");
    g.clearRect(0, 0, this.canvas.width, this.canvas.height);
    g.fillStyle = "#8b8778";
    g.font = `${Math.round(0.07 * this.canvas.width)}px system-ui, sans-serif`;
    g.textAlign = "center";
    g.fillText("▶ point here to play", this.canvas.width / 2, this.canvas.height / 2);
    this.canvas.dataset.state = "idle";
    this.canvas.dataset.progress = "0";
  }

  play() {
    cancelAnimationFrame(this.frame);
    this.plays += 1;
    this.canvas.dataset.plays = String(this.plays);
    this.canvas.dataset.state = "playing";
    const start = performance.now();
    const step = (now) => {
      const tau = (now - start) / 1000;
      this.draw(tau);
      if (tau >= this.end) {
        this.canvas.dataset.state = "done";
        this.canvas.dataset.playedMs = String(Math.round(now - start));
        return;
      }
      this.frame = requestAnimationFrame(step);
    };
    this.frame = requestAnimationFrame(step);
  }

  stop() {
    cancelAnimationFrame(this.frame);
    this.idle();
  }

  draw(tau) {
    const g = this.canvas.getContext("2d");
    g.clearRect(0, 0, this.canvas.width, this.canvas.height);
    g.lineWidth = this.lw;
    g.lineCap = "round";
    g.lineJoin = "round";
    g.strokeStyle = "#1b2a49";
    let drawn = 0;
    let pen = null;
    for (const s of this.strokes) {
      if (s.t[0] > tau) break;
      g.beginPath();
      g.moveTo(...this.px(s.x[0], s.y[0]));
      let i = 1;
      for (; i < s.t.length && s.t[i] <= tau; i++) g.lineTo(...this.px(s.x[i], s.y[i]));
      drawn += i;
      if (i < s.t.length) { // inside this stroke: the pen is between two samples
        const f = (tau - s.t[i - 1]) / Math.max(s.t[i] - s.t[i - 1], 1e-9);
        pen = this.px(s.x[i - 1] + f * (s.x[i] - s.x[i - 1]), s.y[i - 1] + f * (s.y[i] - s.y[i - 1]));
        g.lineTo(...pen);
      }
      g.stroke();
    }
    if (pen) {
      g.fillStyle = "#c0392b";
      g.beginPath();
      g.arc(pen[0], pen[1], this.lw * 1.6, 0, 2 * Math.PI);
      g.fill();
    }
    this.canvas.dataset.tau = tau.toFixed(4); // s since the play began (for tests)
    this.canvas.dataset.progress = String(drawn); // samples with t <= tau, drawn
  }
}

// ---- the questionnaire ----------------------------------------------------------------------

const state = { pid: null, session: null, index: 0, players: [], chosen: null, shownAt: 0 };

function renderItem() {
  const item = state.session.items[state.index];
  state.chosen = null;
  state.players = [];
  $("#position").textContent = String(state.index + 1);
  $("#char").textContent = `“${item.char}”`;
  $("#item").dataset.itemId = item.item_id;
  for (const r of document.querySelectorAll("input[name=confidence]")) r.checked = false;
  const box = $("#options");
  box.replaceChildren();
  item.options.forEach((opt, i) => {
    const fig = document.createElement("figure");
    fig.className = "option";
    fig.dataset.sampleId = opt.sample_id;
    const canvas = document.createElement("canvas");
    canvas.tabIndex = 0;
    canvas.setAttribute("aria-label", `sample ${i + 1}: point at it to watch it being written`);
    const pick = document.createElement("button");
    pick.type = "button";
    pick.className = "pick";
    pick.textContent = "The robot's";
    pick.setAttribute("aria-pressed", "false");
    fig.append(canvas, pick);
    box.append(fig);
    const player = new Player(opt, canvas);
    state.players.push(player);
    canvas.addEventListener("pointerenter", () => player.play());
    canvas.addEventListener("pointerleave", () => player.stop());
    canvas.addEventListener("pointercancel", () => player.stop());
    canvas.addEventListener("focus", () => player.play());
    canvas.addEventListener("blur", () => player.stop());
    pick.addEventListener("click", () => {
      state.chosen = opt.sample_id;
      for (const f of box.children) {
        const on = f === fig;
        f.classList.toggle("chosen", on);
        f.querySelector(".pick").setAttribute("aria-pressed", String(on));
      }
      updateNext();
    });
  });
  state.shownAt = performance.now();
  updateNext();
  say("");
}

function confidence() {
  const r = document.querySelector("input[name=confidence]:checked");
  return r ? Number(r.value) : null;
}

function updateNext() {
  $("#next").disabled = !(state.chosen && confidence());
}

async function next() {
  const item = state.session.items[state.index];
  const answer = {
    participant: state.pid,
    item_id: item.item_id,
    chosen: state.chosen,
    confidence: confidence(),
    options: item.options.map((o) => o.sample_id),
    plays: state.players.map((p) => p.plays),
    elapsed_ms: Math.round(performance.now() - state.shownAt),
  };
  if (!answer.chosen || !answer.confidence) return; // Next is disabled then
  $("#next").disabled = true;
  try {
    await call("responses", answer);
  } catch (err) {
    if (err.status === 409) {
      say(err.message);
      await resume();
      return;
    }
    say(`Your answer was not saved (${err.message}); please try again.`);
    updateNext();
    return;
  }
  state.index += 1;
  advance();
}

function advance() {
  if (state.index >= state.session.items.length) {
    show("done");
    return;
  }
  show("item");
  renderItem();
}

async function resume() {
  state.session = await call(`session/${state.pid}`);
  state.index = state.session.answered;
  for (const el of document.querySelectorAll(".n-items")) {
    el.textContent = String(state.session.items.length);
  }
  if (!state.session.started) show("intro");
  else advance();
}

async function start(event) {
  event.preventDefault();
  const form = new FormData($("#demographics"));
  const demographics = {};
  const age = form.get("age");
  if (age) demographics.age = Number(age);
  for (const k of ["gender", "handedness"]) if (form.get(k)) demographics[k] = form.get(k);
  $("#start").disabled = true;
  try {
    await call("start", { participant: state.pid, demographics });
  } catch (err) {
    say(err.message);
    $("#start").disabled = false;
    return;
  }
  await resume();
}

async function main() {
  state.pid = participantId();
  $("#demographics").addEventListener("submit", start);
  $("#next").addEventListener("click", next);
  $("#confidence").addEventListener("change", updateNext);
  window.addEventListener("resize", () => state.players.forEach((p) => { p.fit(); p.stop(); }));
  try {
    await resume();
  } catch (err) {
    say(`The study cannot be loaded: ${err.message}`);
  }
}

main();
