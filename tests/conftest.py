"""Shared fixtures: short synthetic scenes rendered once per test session."""

from __future__ import annotations

import os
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
