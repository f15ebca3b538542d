"""A multi-host quill deployment in Linux network namespaces, and the trust figures measured on it.

`NetnsLab` builds hosts as network namespaces joined by veth links to a bridge in the router's
namespace (`10.213.0.0/24` by default; the router is `.1`). The calling process is the *client
host* (the root namespace gets one veth to the bridge, `.254`), so its own zenoh sessions reach
the deployment like a dialogue manager on another machine would. `Deployment` runs the router
(`python -m quill.transport.router`, TLS + user/password + `QUILL_ACL`) and each service in
client mode in its host (`ip netns exec`), with a throwaway CA and certificates (`make_pki`).

The figures of tracker issue 14 (`quill bench trust`):

- `unauthorized_puts(dep)`: attacks by an authenticated identity with no role (forged
  snapshot, demonstrations put and queried, a controller write put and queried, a recorder
  `stop`, a rogue synthesis queryable) that got through: 0 expected;
- `failover(dep)`: synthesis queries failed by 8 clients while one of two synthesizers is
  SIGKILLed: 0 expected;
- `router_restart(dep)`: seconds from the new router listening to every service alive again
  and answering: <= 5 expected.

`trust_figures()` builds everything, measures the three, tears it down. Needs root and `ip`
(`netns_unavailable()` says why not).
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quill import keys
from quill.access import Pki, make_pki
from quill.config import Settings, load_settings
from quill.signing import keygen

__all__ = [
    "Deployment",
    "NetnsLab",
    "Node",
    "Pki",
    "failover",
    "make_pki",
    "netns_unavailable",
    "router_restart",
    "trust_figures",
    "unauthorized_puts",
]

SUBNET = "10.213.0"
ROUTER_PORT = 7447
LEASE_MS = 3000  # zenoh link lease: a cut link is noticed in ~3 s, not the default 10 s
USERS = ("learner", "synthesizer", "controller", "recorder", "tablet", "dialogue", "viewer")
SERVICE_TIMEOUT_S = 120.0  # a cold start imports scikit-learn and pinocchio


def _run(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip()}")
    return proc


def netns_unavailable(subnet: str = SUBNET) -> str | None:
    """Why network namespaces cannot be used here (None: they can)."""
    if os.name != "posix" or not sys.platform.startswith("linux"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (run as root, or in CI with sudo)"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    probe = f"qmh-probe-{os.getpid()}"
    if _run("netns", "add", probe, check=False).returncode != 0:
        return "`ip netns add` failed (no CAP_SYS_ADMIN in this container?)"
    _run("netns", "del", probe, check=False)
    routes = _run("route", "show", check=False).stdout
    net = ipaddress.ip_network(f"{subnet}.0/24")
    for line in routes.splitlines():
        dest = line.split()[0] if line.strip() else ""
        with contextlib.suppress(ValueError):
            if dest != "default" and ipaddress.ip_network(dest, strict=False).overlaps(net):
                return f"{net} is already routed here ({line.strip()}); pick another subnet"
    return None


# --- certificates ----------------------------------------------------------------------------


# --- namespaces --------------------------------------------------------------------------------


class NetnsLab:
    """Hosts as network namespaces on one bridge (in the router's namespace); see module doc."""

    def __init__(self, subnet: str = SUBNET, tag: str | None = None) -> None:
        self.subnet = subnet
        self.tag = tag or f"{os.getpid() % 100000}"
        self.router_ns = f"qmh{self.tag}-router"
        self.router_ip = f"{subnet}.1"
        self.hosts: dict[str, tuple[str, str, str]] = {}  # name -> (netns or "", ip, bridge port)
        self._root_veth: str | None = None

    def __enter__(self) -> NetnsLab:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def start(self) -> None:
        ns = self.router_ns
        _run("netns", "add", ns)
        _run("-n", ns, "link", "set", "lo", "up")
        _run("-n", ns, "link", "add", "br0", "type", "bridge")
        _run("-n", ns, "addr", "add", f"{self.router_ip}/24", "dev", "br0")
        _run("-n", ns, "link", "set", "br0", "up")

    def _port(self, index: int) -> tuple[str, str]:
        return f"qv{self.tag}h{index}", f"qp{self.tag}h{index}"

    def add_host(self, name: str) -> str:
        """A new host namespace linked to the bridge; its IP address."""
        index = len(self.hosts) + 2
        ns, ip = f"qmh{self.tag}-{name}", f"{self.subnet}.{index}"
        host_end, bridge_end = self._port(index)
        _run("netns", "add", ns)
        _run("-n", ns, "link", "set", "lo", "up")
        _run(
            "link", "add", host_end, "netns", ns, "type", "veth",
            "peer", "name", bridge_end, "netns", self.router_ns,
        )  # fmt: skip
        self._attach(bridge_end)
        _run("-n", ns, "addr", "add", f"{ip}/24", "dev", host_end)
        _run("-n", ns, "link", "set", host_end, "up")
        self.hosts[name] = (ns, ip, bridge_end)
        return ip

    def add_root_host(self, name: str = "client") -> str:
        """Link this process's own (root) namespace to the bridge as host `name`; its IP."""
        ip = f"{self.subnet}.254"
        host_end, bridge_end = self._port(254)
        _run(
            "link",
            "add",
            host_end,
            "type",
            "veth",
            "peer",
            "name",
            bridge_end,
            "netns",
            self.router_ns,
        )
        self._root_veth = host_end
        self._attach(bridge_end)
        _run("addr", "add", f"{ip}/24", "dev", host_end)
        _run("link", "set", host_end, "up")
        self.hosts[name] = ("", ip, bridge_end)
        return ip

    def _attach(self, bridge_end: str) -> None:
        _run("-n", self.router_ns, "link", "set", bridge_end, "master", "br0")
        _run("-n", self.router_ns, "link", "set", bridge_end, "up")

    def netns(self, host: str) -> str:
        return self.router_ns if host == "router" else self.hosts[host][0]

    def link(self, host: str, up: bool) -> None:
        """Cut (`up=False`) or restore the cable of `host` (its port on the bridge)."""
        _run("-n", self.router_ns, "link", "set", self.hosts[host][2], "up" if up else "down")

    def close(self) -> None:
        """Delete every namespace (their veths go with them) and the root veth."""
        for ns, _ip, _port in self.hosts.values():
            if ns:
                _run("netns", "del", ns, check=False)
        _run("netns", "del", self.router_ns, check=False)
        if self._root_veth:
            _run("link", "del", self._root_veth, check=False)
        self.hosts.clear()


class Node:
    """One process in one host namespace; output goes to a log file."""

    def __init__(self, netns: str, args: list[str], env: dict[str, str], log: Path) -> None:
        self.args, self.log = args, log
        prefix = ["ip", "netns", "exec", netns] if netns else []
        with log.open("ab") as out:
            self.proc = subprocess.Popen(
                [*prefix, sys.executable, *args],
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self, sig: int = signal.SIGKILL, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout)

    def tail(self, lines: int = 15) -> str:
        with contextlib.suppress(OSError):
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        return ""


# --- the deployment ----------------------------------------------------------------------------


@dataclass
class Deployment:
    """Router + services across the lab's hosts, TLS + user/password + ACL (module doc)."""

    lab: NetnsLab
    folder: Path
    model_dir: Path
    data: list[Path]
    pki: Pki | None = None
    passwords: dict[str, str] = field(default_factory=dict)
    nodes: dict[str, Node] = field(default_factory=dict)
    hosts: dict[str, str] = field(default_factory=dict)  # node name -> host
    router_log: str | None = None  # RUST_LOG of the router, e.g. to see the ACL's denials
    acl: bool = True  # False: the router without its access control (to see the attacks work)

    def __post_init__(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self.pki = self.pki or make_pki(self.folder / "pki", ["router", self.lab.router_ip])
        self.passwords = self.passwords or {u: f"{u}-{os.urandom(6).hex()}" for u in USERS}
        users = self.folder / "users.txt"
        users.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
        users.chmod(0o600)
        # The learner signs snapshots, every synthesizer verifies them (quill.signing): the
        # hosts share no model folder, so the pair is made here and each side given its file.
        self.signing_key, self.trusted_key = keygen(self.folder / "keys", force=True)
        self.config = self.folder / "quill.yaml"
        zenoh = {"transport/link/tx/lease": LEASE_MS, "transport/link/tx/keep_alive": 4}
        self.config.write_text(json.dumps({"zenoh": zenoh}))

    @property
    def endpoint(self) -> str:
        return f"tls/{self.lab.router_ip}:{ROUTER_PORT}"

    def env(self, user: str | None, **extra: str) -> dict[str, str]:
        """The environment of a client-mode process authenticated as `user`."""
        env = {k: v for k, v in os.environ.items() if not k.startswith(("QUILL_", "RUST_LOG"))}
        env.update(
            PYTHONUNBUFFERED="1",
            QUILL_CONFIG=str(self.config),
            QUILL_MODE="client",
            QUILL_CONNECT=self.endpoint,
            QUILL_CONNECT_TIMEOUT="60",
            QUILL_TLS_ROOT_CA=str(self.pki.ca),
            QUILL_LOG="error",
        )
        if user is not None:
            env.update(QUILL_USER=user, QUILL_PASSWORD=self.passwords.get(user, "wrong"))
        env.update(extra)
        return env

    def settings(self, user: str, **overrides: Any) -> Settings:
        """Settings of an in-process client session (this is the client host) as `user`."""
        return load_settings(self.env(user), **overrides)

    def start_router(self) -> Node:
        env = self.env(
            None,
            QUILL_MODE="router",
            QUILL_LISTEN=self.endpoint,
            QUILL_TLS_CERT=str(self.pki.cert),
            QUILL_TLS_KEY=str(self.pki.key),
            QUILL_AUTH_DICTIONARY=str(self.folder / "users.txt"),
            QUILL_ACL="1" if self.acl else "0",
        )
        env.pop("QUILL_CONNECT")
        if self.router_log:
            env["RUST_LOG"] = self.router_log
        return self._spawn("router", "router", ["-m", "quill.transport.router"], env)

    def start(self, name: str, host: str, user: str, args: list[str], **extra: str) -> Node:
        """Run `python ARGS` on `host` as `user` (node `name`, log `<name>.log`)."""
        env = self.env(user, **extra)
        return self._spawn(name, host, args, env)

    def _spawn(self, name: str, host: str, args: list[str], env: dict[str, str]) -> Node:
        node = Node(self.lab.netns(host), args, env, self.folder / f"{name}.log")
        self.nodes[name], self.hosts[name] = node, host
        return node

    def start_services(self) -> None:
        """Learner on `learner`, synthesizers on `synth1`/`synth2`, controller and recorder on
        `control`, as the hosts' user names say."""
        model = ["--model-dir", str(self.model_dir), "--chars", "ab", "--n-estimators", "4"]
        data = os.pathsep.join(map(str, self.data))
        self.start(
            "learner", "learner", "learner", ["-m", "quill_services.learner", *model],
            QUILL_DATA=data, QUILL_SNAPSHOT_KEY=str(self.signing_key),
        )  # fmt: skip
        for i in (1, 2):
            self.start_synthesizer(f"synthesizer-{i}", f"synth{i}")
        self.start("controller", "control", "controller", ["-m", "quill_services.controller"])
        self.start(
            "recorder", "control", "recorder", ["-m", "quill_services.recorder"],
            QUILL_RECORDINGS_DIR=str(self.folder / "recordings"),
        )  # fmt: skip

    def start_synthesizer(self, name: str, host: str) -> Node:
        args = ["-m", "quill_services.synthesizer", "--name", name]
        return self.start(
            name, host, "synthesizer", args, QUILL_SNAPSHOT_TRUSTED_KEY=str(self.trusted_key)
        )

    def services(self) -> set[str]:
        """Names of the running service nodes (the router excluded)."""
        return {n for n, node in self.nodes.items() if n != "router" and node.alive()}

    def wait_alive(self, session: Any, names: set[str], timeout: float) -> None:
        """Wait for these liveliness tokens; a clear error naming who is missing otherwise."""
        from quill.transport import alive_services, wait_alive

        dead = lambda: any(not self.nodes[n].alive() for n in names if n in self.nodes)  # noqa: E731
        if not wait_alive(session, names, timeout, cancel=dead):
            seen = alive_services(session)
            missing = sorted(set(names) - seen)
            logs = "; ".join(f"{n}: {self.nodes[n].tail(5)}" for n in missing if n in self.nodes)
            raise TimeoutError(f"not alive within {timeout:g} s: {missing} (seen {seen}); {logs}")

    def router_listening(self) -> bool:
        """A TCP connection to the router's port succeeds (from this, the client host)."""
        with (
            contextlib.suppress(OSError),
            socket.create_connection((self.lab.router_ip, ROUTER_PORT), timeout=0.5),
        ):
            return True
        return False

    def close(self) -> None:
        for node in self.nodes.values():
            with contextlib.suppress(Exception):
                node.kill(signal.SIGKILL, timeout=10)


def build(folder: Path, model_dir: Path, data: list[Path], subnet: str = SUBNET) -> Deployment:
    """The lab's six hosts (router, learner, synth1, synth2, control, client = this process)
    and a deployment on them, nothing started yet."""
    lab = NetnsLab(subnet)
    lab.start()
    try:
        for host in ("learner", "synth1", "synth2", "control"):
            lab.add_host(host)
        lab.add_root_host("client")
        return Deployment(lab, folder, model_dir, data)
    except Exception:
        lab.close()
        raise


# --- the figures ---------------------------------------------------------------------------


def _collector(session: Any, key_expr: str) -> tuple[list[tuple[str, bytes]], Any]:
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on(sample: Any) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    return got, session.declare_subscriber(key_expr, on)


def _forged_snapshot(model_dir: Path, victim: str = "a", source: str = "b") -> bytes:
    """The stored model of `source` relabelled as `victim`, version 999, its hash recomputed
    (the issue's attack: a well-formed snapshot from the wrong peer)."""
    from quill import model_store, snapshot
    from quill.wire import snapshot_message

    raw = (Path(model_dir) / model_store.snapshot_name(source)).read_bytes()
    header, body = snapshot.split(raw)
    payload = snapshot.seal({**header, "char": victim, "version": 999}, body)
    return snapshot_message(payload).to_json()


def unauthorized_puts(dep: Deployment, timeout: float = 2.0) -> dict[str, Any]:
    """Attacks by `viewer` (authenticated, no role) from the client host; how many got
    through (`accepted`), after a positive control that the watcher sees an allowed put."""
    import zenoh

    from quill.client import QuillClient, strokes_of
    from quill.messages.controller import WriteRequest
    from quill.messages.demo import Demonstration
    from quill.messages.recorder import RecorderControl
    from quill.transport import wait_until

    marker = f"attack-{os.getpid()}-{time.monotonic_ns() % 10**9}"
    attacks: dict[str, bool] = {}
    with (
        QuillClient(dep.settings("viewer"), timeout=10.0) as watcher,
        QuillClient(dep.settings("viewer"), timeout=10.0) as attacker,
        QuillClient(dep.settings("tablet"), timeout=10.0) as tablet,
    ):
        letter, other = watcher.synthesize("a", count=2, seed=7)  # two different demos
        learner_before = watcher.learner_models(timeout=10.0).by_char()

        def demo(writer: str, strokes: Any = letter) -> bytes:
            return Demonstration(char="a", strokes=strokes_of(strokes), writer=writer).to_json()

        got, _sub = _collector(watcher.session, "quill/**")
        seen = lambda: {p for _k, p in got}  # noqa: E731
        # Positive control: an allowed put (a tablet's demonstration) reaches the watcher.
        control = demo(f"{marker}-ok")
        sent = 0

        def control_seen() -> bool:
            nonlocal sent
            if control in seen():
                return True
            sent += 1
            tablet.session.put(keys.demo("a"), control)
            return False

        if not wait_until(control_seen, timeout=15.0, interval=0.5):
            raise RuntimeError("the watcher never saw the allowed control put; check the lab")
        forged = _forged_snapshot(dep.model_dir)
        bad_demo = demo(marker, other)
        write = WriteRequest(trajectory=letter, request_id=marker).to_json()
        s = attacker.session
        s.put(keys.model("a"), forged)
        s.put(keys.demo("a"), bad_demo)
        s.put(keys.controller("write"), write)

        def answered(key: str, payload: bytes) -> bool:
            return any(True for _r in s.get(key, payload=payload, timeout=timeout))

        attacks["demo_query"] = answered(keys.demo("a"), bad_demo)
        attacks["controller_write_query"] = answered(keys.controller("write"), write)
        stop = RecorderControl(action="stop").to_json()
        attacks["recorder_stop"] = answered(keys.RECORDER_CONTROL, stop)
        # A rogue synthesis queryable must not answer an honest client.
        rogue = s.declare_queryable(
            keys.synth("b"), lambda q: (q.reply(q.key_expr, marker.encode()), q.drop())
        )

        def rogue_answered() -> bool:
            replies = tablet.session.get(
                keys.synth("b"),
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=timeout,
            )
            return any(
                r.ok is not None and r.ok.payload.to_bytes() == marker.encode() for r in replies
            )

        def breaches() -> dict[str, bool]:
            now = seen()
            held = watcher.models(timeout=10.0)["a"]
            learner = watcher.learner_models(timeout=10.0).by_char()["a"]
            return {
                "rogue_reply": rogue_answered(),
                "model_put": forged in now,
                "demo_put": bad_demo in now,
                "controller_write_put": write in now,
                "model_replaced": held.version >= 999,
                "demo_stored": learner.n_demos > learner_before["a"].n_demos + sent,
            }

        found: dict[str, bool] = {}

        def breached() -> bool:
            for name, hit in breaches().items():  # once seen, a breach stays counted
                found[name] = found.get(name, False) or hit
            return all(found.values())

        # Expected to time out: give every breach a while to show before calling it none.
        wait_until(breached, 3 * timeout, interval=0.3)
        attacks.update(found)
        rogue.undeclare()
    return {"accepted": sum(attacks.values()), "attacks": attacks, "control_puts": sent}


def failover(
    dep: Deployment,
    victim: str = "synthesizer-1",
    clients: int = 8,
    before: int = 40,
    after: int = 160,
    min_after_s: float = 2.0,
    timeout_s: float = 60.0,
) -> dict[str, Any]:
    """`clients` threads query synthesis in a loop; once `before` answers came, `victim` is
    SIGKILLed; the run stops after `after` more answers and `min_after_s`. Failed queries are
    counted; `served_before_kill` says which replicas answered (both should have)."""
    from quill.client import QuillClient
    from quill.transport import RequestError

    lock = threading.Lock()
    counts = {"ok": 0, "failed": 0, "ok_after_kill": 0}
    errors: list[str] = []
    killed, done = threading.Event(), threading.Event()
    killed_at = [0.0]
    served: dict[str, int] = {}

    def on_event(sample: Any) -> None:  # quill/events/<synthesizer>/synth
        if not killed.is_set():
            name = str(sample.key_expr).split("/")[2]
            with lock:
                served[name] = served.get(name, 0) + 1

    watcher = QuillClient(dep.settings("viewer")).open()
    events = watcher.session.declare_subscriber(f"{keys.ROOT}/events/*/synth", on_event)

    def worker(i: int) -> None:
        with QuillClient(dep.settings("viewer"), timeout=15.0) as quill:
            n = 0
            while not done.is_set():
                n += 1
                try:
                    letters = quill.synthesize("ab"[i % 2], count=1, seed=i * 1000 + n)
                    good = len(letters) == 1
                except RequestError as exc:
                    good = False
                    errors.append(f"{exc.code}: {exc.message}")
                with lock:
                    counts["ok" if good else "failed"] += 1
                    if good and killed.is_set():
                        counts["ok_after_kill"] += 1
                    if counts["ok"] >= before and not killed.is_set():
                        killed.set()
                        killed_at[0] = time.monotonic()
                        dep.nodes[victim].kill(signal.SIGKILL)
                    long_enough = time.monotonic() - killed_at[0] >= min_after_s
                    if counts["ok_after_kill"] >= after and long_enough:
                        done.set()

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(clients)]
    started = time.monotonic()
    for t in threads:
        t.start()
    done.wait(timeout_s)
    done.set()
    for t in threads:
        t.join(30)
    events.undeclare()
    watcher.close()
    return {
        "failed": counts["failed"],
        "queries": counts["ok"] + counts["failed"],
        "after_kill": counts["ok_after_kill"],
        "killed": killed.is_set(),
        "served_before_kill": served,
        "seconds": round(time.monotonic() - started, 2),
        "errors": errors[:5],
    }


def router_restart(dep: Deployment, timeout: float = 30.0) -> dict[str, Any]:
    """SIGKILL the router, start a new one; seconds from it listening to every service alive
    (seen by a fresh client session) and a synthesis query answered."""
    from quill.client import QuillClient
    from quill.transport import wait_until

    services = dep.services()
    killed_at = time.monotonic()
    dep.nodes["router"].kill(signal.SIGKILL)
    dep.start_router()
    if not wait_until(dep.router_listening, timeout, interval=0.02):
        raise TimeoutError(f"the new router never listened: {dep.nodes['router'].tail()}")
    listening_at = time.monotonic()
    with QuillClient(dep.settings("viewer"), timeout=timeout) as quill:
        dep.wait_alive(quill.session, services, timeout)
        quill.synthesize("a", count=1, seed=1)
    recovered_at = time.monotonic()
    return {
        "recover_s": round(recovered_at - listening_at, 3),
        "from_kill_s": round(recovered_at - killed_at, 3),
        "services": sorted(services),
    }


def _measure(dep: Deployment, progress: Callable[[str], None]) -> dict[str, Any]:
    from quill.client import QuillClient

    dep.start_router()
    dep.start_services()
    with QuillClient(dep.settings("viewer"), timeout=30.0) as quill:
        dep.wait_alive(quill.session, {"router", *dep.services()}, SERVICE_TIMEOUT_S)
        quill.wait_for_models("ab", timeout=60)
    progress("deployment up")
    attacks = unauthorized_puts(dep)
    progress(f"unauthorized puts accepted: {attacks['accepted']}")
    fail = failover(dep)
    progress(f"failover failed queries: {fail['failed']} of {fail['queries']}")
    restart = router_restart(dep)
    progress(f"router restart recovered in {restart['recover_s']} s")
    return {
        "unauthorized_puts_accepted": attacks["accepted"],
        "failover_failed_queries": fail["failed"],
        "router_restart_recover_s": restart["recover_s"],
        "details": {"attacks": attacks, "failover": fail, "router_restart": restart},
    }


def trust_figures(
    model_dir: Path | None = None,
    data: list[Path] | None = None,
    workdir: Path | None = None,
    progress: Callable[[str], None] = lambda _msg: None,
) -> dict[str, Any]:
    """Build the lab, run the deployment, measure the three figures (module doc); tear down.

    `model_dir`: snapshots of 'a' and 'b' (trained here from `data`, 4 kinematic trees, when
    None); `data`: the UJI v1 folder(s) (default QUILL_DATA). Raises RuntimeError with the
    reason when network namespaces are unavailable.
    """
    reason = netns_unavailable()
    if reason:
        raise RuntimeError(f"multi-host figures need network namespaces: {reason}")
    settings = load_settings()
    data = data or list(settings.data)
    owned = workdir is None
    workdir = Path(tempfile.mkdtemp(prefix="quill-trust-")) if owned else workdir
    try:
        if model_dir is None:
            model_dir = _train_small(workdir / "models", data)
        dep = build(workdir / "lab", model_dir, data)
        try:
            return _measure(dep, progress)
        finally:
            dep.close()
            dep.lab.close()
    finally:
        if owned:
            shutil.rmtree(workdir, ignore_errors=True)


def _train_small(out: Path, data: list[Path]) -> Path:
    from quill import model_store
    from quill.datasets import load_paths
    from quill.training import select, train

    result = train(
        select(load_paths(data).samples, "ab"),
        {"kinematics": True, "n_estimators": 4, "random_state": 0},
        progress=False,
    )
    out.mkdir(parents=True, exist_ok=True)
    for char, payload in result.snapshots.items():
        model_store.save(out, payload, char)
    return out


if __name__ == "__main__":  # python -m quill.bench.multihost: the figures as JSON lines
    figures = trust_figures(progress=lambda m: print(m, file=sys.stderr, flush=True))
    for name in (
        "unauthorized_puts_accepted",
        "failover_failed_queries",
        "router_restart_recover_s",
    ):
        print(json.dumps({"metric": name, "value": figures[name]}))
    print(json.dumps({"metric": "details", "value": figures["details"]}, default=str))
