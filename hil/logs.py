"""Frame logs (candump .log and Vector .asc via python-can) and their cantools check."""
from __future__ import annotations

from pathlib import Path

import can
import cantools


class FrameLog:
    """Every frame of a run, written to <stem>.log (candump format) and <stem>.asc when it closes.

    The frames are kept in memory during the run and formatted by python-can's writers only at
    :meth:`close`: formatting two log lines per frame on the tick path cost the lock-step HIL about a
    tenth of its tick in User-Mode Linux.  A run that dies before ``close`` writes no log.
    """

    def __init__(self, stem: str | Path) -> None:
        self.stem = Path(stem)
        self.stem.parent.mkdir(parents=True, exist_ok=True)
        self.frames: list[can.Message] = []

    def __call__(self, msg: can.Message) -> None:
        self.frames.append(msg)

    def close(self) -> None:
        writers = [can.CanutilsLogWriter(str(self.stem.with_suffix(".log")), channel="vcan0"),
                   can.ASCWriter(str(self.stem.with_suffix(".asc")), channel=1)]
        try:
            for msg in self.frames:
                for w in writers:
                    w.on_message_received(msg)
        finally:
            for w in writers:
                w.stop()
        self.frames = []

    @property
    def paths(self) -> list[Path]:
        return [self.stem.with_suffix(".log"), self.stem.with_suffix(".asc")]


def check_log(log_path: str | Path, dbc_path: str | Path, allow: set[tuple[int, int]] | None = None) -> dict:
    """Decode every frame of a log with cantools; report frames that fail.

    ``allow``: (id, length) pairs expected not to decode (injected unknown-id / wrong-DLC frames), counted
    separately, not as failures.  Returns {"frames", "decoded", "expected_undecodable", "failures"}.
    """
    db = cantools.database.load_file(str(dbc_path))
    res = {"frames": 0, "decoded": 0, "expected_undecodable": 0, "failures": []}
    for msg in can.LogReader(str(log_path)):
        res["frames"] += 1
        try:
            db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
            res["decoded"] += 1
        except Exception as e:  # cantools raises KeyError / DecodeError variants
            if allow is not None and (msg.arbitration_id, len(msg.data)) in allow:
                res["expected_undecodable"] += 1
            else:
                res["failures"].append({"id": msg.arbitration_id, "len": len(msg.data), "error": repr(e)})
    return res
