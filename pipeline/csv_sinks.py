"""CSV outputs of `process` and `replay`: tracks, pushes, intent timeline.

Each call's rows are written and flushed together (one system call per frame rather than one
per line), so that a killed run leaves complete lines behind.
Numbers are written with fixed decimals so that the same input gives byte-identical files.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from pathlib import Path

from pipeline.errors import InputError
from pipeline.records import LABELS, IntentEstimate, PushEvent, Track, ns_to_s

TRACKS_HEADER = ("frame", "t_s", "track_id", "color", "x_m", "y_m", "vx_mps", "vy_mps", "visible")
PUSHES_HEADER = ("track_id", "color", "t_start_s", "t_end_s", "x_start_m", "y_start_m", "x_end_m", "y_end_m")
TIMELINE_HEADER = ("t_s", "label", "p_to_line", "p_to_wall", "p_to_groups")

OUTPUT_FILES = ("tracks.csv", "pushes.csv", "timeline.csv")


class _CsvSink:
    header: tuple[str, ...] = ()

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.rows = 0
        try:
            self._fh: io.TextIOBase | None = self.path.open("w", newline="")
            self._writer = csv.writer(self._fh, lineterminator="\n")
            self._writer.writerow(self.header)
            self._fh.flush()
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def _write(self, rows: Iterable[tuple]) -> None:
        assert self._fh is not None, "sink already closed"
        try:
            rows = list(rows)
            self._writer.writerows(rows)
            self.rows += len(rows)
            self._fh.flush()
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def _write_text(self, lines: list[str]) -> None:
        """Rows already spelled as csv.writer would, each ending in a line break."""
        assert self._fh is not None, "sink already closed"
        try:
            self._fh.write("".join(lines))
            self.rows += len(lines)
            self._fh.flush()
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.close()
            except OSError as exc:
                raise InputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# One tracks.csv row: the text csv.writer makes of the same fields when none needs quoting.
_TRACK_ROW = "%d,%.6f,%d,%s,%.5f,%.5f,%.5f,%.5f,%d\n"


def _needs_no_quoting(value: object) -> bool:
    """True when csv.writer writes the str `value` as it is (no delimiter, quote or line break)."""
    if type(value) is not str:
        return False
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([value])
    return buf.getvalue() == value + "\n"


class TracksCsv(_CsvSink):
    header = TRACKS_HEADER

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._plain: dict[object, bool] = {}

    def write(self, tracks: Iterable[Track]) -> None:
        tracks = list(tracks)
        plain = self._plain
        for t in tracks:
            if plain.get(t.color) is None:
                plain[t.color] = _needs_no_quoting(t.color)
        if all(plain[t.color] for t in tracks):
            self._write_text(
                [
                    _TRACK_ROW
                    % (t.frame, ns_to_s(t.t_ns), t.track_id, t.color, *t.xy_m, *t.v_mps, int(t.visible))
                    for t in tracks
                ]
            )
            return
        self._write(
            (
                t.frame,
                f"{ns_to_s(t.t_ns):.6f}",
                t.track_id,
                t.color,
                f"{t.xy_m[0]:.5f}",
                f"{t.xy_m[1]:.5f}",
                f"{t.v_mps[0]:.5f}",
                f"{t.v_mps[1]:.5f}",
                int(t.visible),
            )
            for t in tracks
        )


class PushesCsv(_CsvSink):
    header = PUSHES_HEADER

    def write(self, pushes: Iterable[PushEvent]) -> None:
        self._write(
            (
                p.track_id,
                p.color,
                f"{ns_to_s(p.t_start_ns):.6f}",
                f"{ns_to_s(p.t_end_ns):.6f}",
                f"{p.start_xy_m[0]:.5f}",
                f"{p.start_xy_m[1]:.5f}",
                f"{p.end_xy_m[0]:.5f}",
                f"{p.end_xy_m[1]:.5f}",
            )
            for p in pushes
        )


class TimelineCsv(_CsvSink):
    header = TIMELINE_HEADER

    def write(self, estimates: Iterable[IntentEstimate]) -> None:
        self._write((f"{ns_to_s(e.t_ns):.3f}", e.label, *(f"{p:.6f}" for p in e.p)) for e in estimates)


def read_timeline(path: Path) -> list[IntentEstimate]:
    """Read a timeline.csv back; InputError on a malformed file."""
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = tuple(next(reader, ()))
            if header != TIMELINE_HEADER:
                raise InputError(f"{path}: header {list(header)} is not {list(TIMELINE_HEADER)}")
            out = []
            for line, row in enumerate(reader, start=2):
                if len(row) != len(TIMELINE_HEADER) or row[1] not in LABELS:
                    raise InputError(f"{path}: line {line} is malformed")
                t_s, label, *p = row
                out.append(IntentEstimate(int(round(float(t_s) * 1e9)), label, tuple(float(v) for v in p)))
            return out
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: malformed timeline ({exc})") from None


def write_headers(out_dir: Path) -> None:
    """tracks.csv, pushes.csv and timeline.csv in `out_dir` holding their header only: what a run
    stopped before its first frame (during the arena calibration) keeps."""
    for name, sink in zip(OUTPUT_FILES, (TracksCsv, PushesCsv, TimelineCsv), strict=True):
        sink(Path(out_dir) / name).close()
