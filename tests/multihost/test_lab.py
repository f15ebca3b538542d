"""The lab's own checks, without namespaces: why it cannot run, and the figures' names."""

from __future__ import annotations

from quill.bench import multihost


def test_without_root_the_reason_is_given(monkeypatch):
    monkeypatch.setattr(multihost.os, "geteuid", lambda: 1000)
    assert "root" in multihost.netns_unavailable()


def test_without_ip_the_reason_is_given(monkeypatch):
    monkeypatch.setattr(multihost.os, "geteuid", lambda: 0)
    monkeypatch.setattr(multihost.shutil, "which", lambda _name: None)
    assert "iproute2" in multihost.netns_unavailable()


def test_trust_figures_refuses_clearly_without_namespaces(monkeypatch):
    import pytest

    monkeypatch.setattr(multihost, "netns_unavailable", lambda: "network namespaces need root")
    with pytest.raises(RuntimeError, match="need network namespaces: network namespaces need root"):
        multihost.trust_figures()
