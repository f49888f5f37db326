"""The JSON lines a subprocess prints (the test tools, ``hmi-*`` commands), read as they come."""

from __future__ import annotations

import json
import subprocess
import threading
import time


class JsonLines:
    """Collects the JSON lines a subprocess prints, in a thread, each with its arrival time."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.lines: list[dict] = []
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            try:
                doc = json.loads(raw)
            except ValueError:
                continue
            with self._changed:
                self.lines.append(doc)
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def wait_for(self, predicate, timeout_s: float) -> dict | None:
        """The first line (from the start) for which ``predicate`` holds, waiting up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._changed:
            while True:
                for doc in self.lines[seen:]:
                    if predicate(doc):
                        return doc
                seen = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._thread.is_alive()):
                    return None
                self._changed.wait(min(left, 0.1))

    def snapshot(self) -> list[dict]:
        with self._changed:
            return list(self.lines)
