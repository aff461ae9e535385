"""Shared fixtures: short synthetic scenes rendered once per test session."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def run_cli(*args: str, timeout: float = 600, env: dict | None = None, cwd: Path | None = None):
    """Run `boxintent ARGS` in a subprocess, as a user would."""
    full_env = {**os.environ, **(env or {})}
    full_env.pop("DISPLAY", None)
    return subprocess.run(
        [sys.executable, "-m", "pipeline.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
        cwd=cwd or REPO,
    )


@pytest.fixture(scope="session", autouse=True)
def _ctrl_c_delivered():
    """A suite started in the background of a script inherits SIGINT ignored, which the CLI respects;
    the Ctrl-C tests need it delivered, as in a terminal (the test of an ignored Ctrl-C sets that up in
    its own child process). Children started from here then get the default disposition."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield


@pytest.fixture(scope="session")
def short_scene(tmp_path_factory) -> Path:
    """A short rendered scene (one goal, 640x480 at 15 fps) with ground truth."""
    from recordings.synth import synth_scene

    out = tmp_path_factory.mktemp("short_scene")
    synth_scene(out, seed=3, goals=1, size=(640, 480), fps=15.0, boxes_per_color="2", progress=False)
    return out


@pytest.fixture(scope="session")
def processed_short_scene(short_scene, tmp_path_factory) -> Path:
    """`boxintent process` outputs for `short_scene`."""
    out = tmp_path_factory.mktemp("processed") / "run"
    result = run_cli("process", str(short_scene / "scene.mp4"), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    return out


def assert_user_error(result, command: str, *words: str, exit_code: int = 2) -> str:
    """A user mistake: exit `exit_code`, no traceback, and stderr's last line is
    `boxintent COMMAND: error: ...` naming every one of `words` (case-insensitive). Returns that line."""
    assert "Traceback" not in result.stderr, result.stderr
    assert result.returncode == exit_code, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert lines, "nothing on stderr"
    last = lines[-1]
    assert last.startswith(f"boxintent {command}: error: "), last
    for word in words:
        assert word.lower() in last.lower(), (word, last)
    return last


def snapshot_files(folder: Path) -> dict[str, bytes]:
    """Every regular file under `folder` (relative path -> bytes), to prove a failed run touched nothing."""
    folder = Path(folder)
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
