// Shared by the tutor and replay pages: the token, the gateway's WebSocket, request ids.

export const token = new URLSearchParams(location.search).get("token") || "";

export function apiUrl(path) {
  return token ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}` : path;
}

let counter = 0;
export function requestId() {
  counter += 1;
  return `r${Date.now().toString(36)}-${counter}`;
}

// A WebSocket to the gateway that reconnects after a loss and says so through onStatus.
export class Gateway {
  constructor(onMessage, onStatus) {
    this.onMessage = onMessage;
    this.onStatus = onStatus;
    this.socket = null;
    this.pending = new Map(); // request_id -> what was asked, until its final reply
    this.open();
  }

  open() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const q = token ? `?token=${encodeURIComponent(token)}` : "";
    const socket = new WebSocket(`${scheme}://${location.host}/ws${q}`);
    this.socket = socket;
    socket.onopen = () => this.onStatus("connected", "");
    socket.onmessage = (ev) => {
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch {
        return;
      }
      this.onMessage(msg);
    };
    socket.onclose = (ev) => {
      if (this.socket !== socket) return;
      const lost = [...this.pending.keys()];
      this.pending.clear();
      const why = ev.reason ? ` (${ev.reason})` : "";
      const what = lost.length
        ? ` ${lost.length} request(s) in flight got no answer: ask again once reconnected.`
        : "";
      this.onStatus("disconnected", `Connection to the gateway lost${why}.${what} Reconnecting…`, lost);
      setTimeout(() => this.open(), 500);
    };
  }

  get ready() {
    return this.socket && this.socket.readyState === WebSocket.OPEN;
  }

  send(message) {
    if (!this.ready) return false;
    this.pending.set(message.request_id, message.schema);
    this.socket.send(JSON.stringify(message));
    return true;
  }

  done(requestId) {
    this.pending.delete(requestId);
  }
}
