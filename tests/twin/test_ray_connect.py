"""Joining Ray: a failed start is one line of ours, not Ray's own retry log."""

from __future__ import annotations

import os

import pytest

ray = pytest.importorskip("ray")

from twin.ray_vector import RayConnectError, connect_ray  # noqa: E402


def test_a_failed_ray_start_drops_rays_own_stderr(monkeypatch: pytest.MonkeyPatch,
                                                  capfd: pytest.CaptureFixture[str]) -> None:
    def failing_init(**_: object) -> None:
        os.write(2, b"gcs_client.cc:210: Failed to get cluster ID (retrying)\n")
        raise ConnectionError("Failed to connect to Ray cluster at auto")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", failing_init)
    with pytest.raises(RayConnectError, match=r"--ray auto: cannot start or reach Ray"):
        connect_ray("auto")
    assert "gcs_client" not in capfd.readouterr().err


def test_a_successful_start_keeps_rays_messages(monkeypatch: pytest.MonkeyPatch,
                                                capfd: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **_: os.write(2, b"Connected to Ray\n"))
    assert connect_ray("auto") is True
    assert "Connected to Ray" in capfd.readouterr().err
