"""Free loopback ports for tests and benchmarks that start their own Zenoh processes."""

from __future__ import annotations

import random
import socket

__all__ = ["free_port_range"]


def free_port_range(n: int, low: int = 20000, high: int = 60000) -> int:
    """A random base port with n consecutive ports free on 127.0.0.1 right now."""
    for _ in range(200):
        base = random.randrange(low, high - n)
        socks = []
        try:
            for port in range(base, base + n):
                s = socket.socket()
                s.bind(("127.0.0.1", port))
                socks.append(s)
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {n} consecutive free loopback ports in [{low}, {high})")
