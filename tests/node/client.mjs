// A Node.js client of the tablet gateway: asks for a letter, then sends it back as a correction.
// Usage: node client.mjs ws://127.0.0.1:PORT/ws CHAR > replies.jsonl (one reply per line).
import WebSocket from "ws";

const [url, char = "a"] = process.argv.slice(2);
const socket = new WebSocket(url);
const out = (msg) => process.stdout.write(`${JSON.stringify(msg)}\n`);
const timer = setTimeout(() => {
  console.error("no final answer within 60 s");
  process.exit(1);
}, 60000);

socket.on("open", () => {
  socket.send(JSON.stringify({ schema: "quill.tablet.Ask", request_id: "node-ask-1", char, deform: [{ kind: "slant", amount: 0.4 }], seed: 3, write: false }));
});
socket.on("message", (data) => {
  const msg = JSON.parse(data.toString());
  out(msg);
  if (msg.schema === "quill.tablet.Letter") {
    // The letter's own strokes, drawn back as pointer strokes on a 0.1 mm/px canvas.
    const strokes = msg.trajectory.strokes.map((s) => ({
      pointer_type: "pen",
      t_ms: s.t.map((t) => 1000 * t),
      x_px: s.x.map((x) => 10 * x),
      y_px: s.y.map((y) => 600 - 10 * y),
      pressure: s.x.map(() => 0.6),
    }));
    socket.send(JSON.stringify({ schema: "quill.tablet.Correction", request_id: "node-fix-1", char, strokes, mm_per_px: 0.1, canvas_px: [800, 600], writer: "node", device: "node test" }));
  } else if (msg.schema === "quill.tablet.Answer" || (msg.schema === "quill.tablet.Error" && msg.request_id)) {
    clearTimeout(timer);
    socket.close();
  }
});
socket.on("error", (err) => {
  console.error(`socket error: ${err.message}`);
  process.exit(1);
});
