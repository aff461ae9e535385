"""The live rerun viewer a run streams to (`--rerun`): finding its executable, starting it, and
telling the user plainly when it cannot show anything.

`rr.spawn()` looks the viewer up on PATH only (a virtual environment's `bin/` is not on it unless
activated), starts it detached and streams to its port whether or not it came up: a viewer that
cannot open a window (an X display that is set but unreachable) exits at once, and the run then
waits forever at its final flush. So the viewer is started here, as a process whose exit is seen,
and the run streams to it only once it listens.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pipeline.errors import BoxIntentError

VIEWER_PORT = 9876  # rerun's own default, so an open viewer started by hand is reused
VIEWER_URL = f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"
# How long a viewer may take to listen, and to keep running once it listens: one that cannot open
# its window exits within a fraction of a second of starting (measured: 0.1 s).
START_TIMEOUT_S = 15.0
WINDOW_GRACE_S = 1.0
# A viewer closed during a run no longer takes data: the end of the run waits this long for it.
FLUSH_TIMEOUT_S = 10.0
_POLL_S = 0.05
_NO_EXECUTABLE = "no rerun viewer executable found; use --rrd FILE to save a recording"
_RERUN_ERROR_CHARS = 300


def viewer_executable() -> Path | None:
    """The rerun viewer executable: on PATH, beside this Python (a virtual environment used without
    activating it), or inside the rerun-sdk wheel; None if there is none."""
    name = "rerun.exe" if sys.platform == "win32" else "rerun"
    candidates = [shutil.which("rerun"), Path(sys.executable).with_name(name)]
    try:
        import rerun_cli

        candidates.append(Path(rerun_cli.__file__).with_name(name))
    except ImportError:
        pass
    for c in candidates:
        if c is not None and Path(c).is_file() and os.access(c, os.X_OK):
            return Path(c)
    return None


def live_viewer_problem() -> str | None:
    """Why a live viewer window cannot open here, or None when it may (checked before anything is written).
    A viewer already listening on VIEWER_PORT takes the stream wherever its window is."""
    if _listening(VIEWER_PORT):
        return None
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display for a live viewer; use --rrd FILE to save a recording"
    if viewer_executable() is None:
        return _NO_EXECUTABLE
    return None


def ensure_viewer() -> str:
    """A viewer listening on VIEWER_PORT (the one already open there, else a new one); returns the
    URL to stream to. Raises BoxIntentError when it exits or does not listen in time, with the
    viewer's own last words, or when another program holds the port."""
    if _listening(VIEWER_PORT):
        if not _answers_http(VIEWER_PORT):
            # A viewer's server answers at once; a program that takes the connection and stays
            # silent would take the stream too, and the run's end would wait on it for ever.
            raise BoxIntentError(
                f"port {VIEWER_PORT} is taken by a program that does not answer as a rerun viewer; "
                "close it, or use --rrd FILE to save a recording"
            )
        return VIEWER_URL
    problem = live_viewer_problem()
    exe = viewer_executable()
    if problem is not None or exe is None:  # exe: none since the check, or a viewer now listening
        raise BoxIntentError(problem or _NO_EXECUTABLE)
    with tempfile.TemporaryFile() as err:
        # The viewer outlives the run, and a Ctrl-C meant for the run: a session (process group) of its own.
        own_group = (
            {"creationflags": subprocess.CREATE_NEW_PROCESS_GROUP} if sys.platform == "win32"
            else {"start_new_session": True}
        )
        proc = subprocess.Popen(
            [str(exe), "--port", str(VIEWER_PORT), "--memory-limit", "75%", "--expect-data-soon"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
            **own_group,
        )
        deadline = time.monotonic() + START_TIMEOUT_S
        listening_since = None
        while True:
            code = proc.poll()
            if code is not None:
                raise BoxIntentError(
                    f"the rerun viewer ({exe}) exited at start, code {code}{_last_error(err)}; "
                    "use --rrd FILE to save a recording"
                )
            now = time.monotonic()
            if listening_since is None and _listening(VIEWER_PORT):
                listening_since = now
            if listening_since is not None and now - listening_since >= WINDOW_GRACE_S:
                return VIEWER_URL
            if now > deadline:
                _stop(proc)
                raise BoxIntentError(
                    f"the rerun viewer ({exe}) did not start within {START_TIMEOUT_S:g} s{_last_error(err)}; "
                    "use --rrd FILE to save a recording"
                )
            time.sleep(_POLL_S)


def _stop(proc: subprocess.Popen) -> None:
    """Kill a viewer that did not come up, with what it started (`rerun` on PATH is often a Python
    wrapper around the real executable)."""
    if sys.platform != "win32":
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # its own session: the group's id is its pid
        except ProcessLookupError:
            pass
    else:
        proc.kill()
    proc.wait()


def _answers_http(port: int) -> bool:
    """Whether the program listening on `port` answers an HTTP request within a second (a rerun
    viewer's server answers any at once, if only with 400)."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0) as s:
            s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
            head = b""
            while len(head) < 4:
                chunk = s.recv(4 - len(head))
                if not chunk:
                    break
                head += chunk
            return head == b"HTTP"
    except OSError:
        return False


def _listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _last_error(err) -> str:
    """': <the viewer's last error line>' from its captured stderr, or '' when it said none."""
    err.seek(0)
    lines = [ln.strip() for ln in err.read().decode("utf-8", "replace").splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("Error") or "ERROR" in ln]
    if not errors:
        return ""
    return ": " + errors[-1][-_RERUN_ERROR_CHARS:]
