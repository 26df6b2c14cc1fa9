"""The run's status channel: one JSON-lines file that the hub writes and others read.

The hub appends one JSON object per line, each with ``event`` and ``time`` (Unix seconds):

* ``waiting``: before iteration 0, every 2 s; ``waiting_for`` names the nodes (and their
  last status) and the hub endpoints not ready yet; ``silent`` lists the nodes the hub has
  not heard within :data:`SILENT_AFTER` seconds (never, or not lately), whom the launcher
  restarts if they stay so (:mod:`zo_field.launch.stall`); ``unready`` lists the nodes
  that have not yet said they are ready;
* ``ready``: with a start gate (``zo-launch --settle``), once, when every node is ready:
  iteration 0 now waits only for the gate, which the launcher opens once the node processes
  are quiet; ``nodes``;
* ``started``: iteration 0 was published; ``nodes``;
* ``unfed``: in iteration 0, when the set changes, and again every :data:`UNFED_AFTER`
  seconds while it is not empty; ``nodes`` lists the agents that have sent no command of it
  for :data:`UNFED_AFTER` seconds yet are alive and have not started (they still say their
  start-up status), most likely deaf: their participant hears nothing, and that still lack
  it (empty once all have sent it). The launcher replaces them, and a replacement that
  stays unfed again (:mod:`zo_field.launch.stall`), and the hub waits for them up to
  :data:`START_GRACE` seconds from iteration 0's start before it holds them;
* ``field_silent``: during the run, when the field has sent no ground truth of the current
  iteration ``k``, nor of any other, for ``seconds`` (at least :data:`FIELD_SILENT_AFTER`),
  said once until it is heard again: its process lives (else the launcher would have ended
  the run) but its participant is most likely stuck, and the launcher restarts it
  (:mod:`zo_field.launch.stall`);
* ``progress``: about once a second; ``k``, ``iterations``, ``ips`` (iterations per
  second since the start), ``centroid_error`` (‖centroid − x*‖, null before x* is heard),
  ``held`` (agent-iterations held in place);
* ``done``: the bag is closed; ``k``, ``seconds`` (from iteration 0 to the bag's close),
  ``stepped_seconds`` (from iteration 0 to the last step, without the wait for the last
  messages in flight: the lockstep's own rate is ``k / stepped_seconds``), ``held``,
  ``refused``;
* ``failed``: the run stopped early (the bag could not be written); ``reason``;
* ``retry``: written by the launcher, not the hub: the nodes missed the start-up deadline,
  every one was ended, and the system starts anew; ``attempt`` (2, …) of ``attempts``. The
  events before it are the failed start's.

The launcher, the benchmarks and the tests read it with :class:`StatusReader`; logs are for
people and are parsed by nobody. A line is written whole and flushed, so a reader sees
whole lines only (a partial last line is left for the next poll).
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any, TextIO

#: The file's name in a run folder.
STATUS_FILE = "status.jsonl"
EVENTS = ("waiting", "ready", "started", "unfed", "field_silent", "progress", "done", "failed",
          "retry")
#: Seconds without a status on /diagnostics after which the hub counts a node that has not
#: started as silent (``waiting``'s ``silent``) and does not start on its old readiness. A
#: node still starting says its readiness every 0.2 s (``zo_msgs_py.runtime.Heartbeat``).
SILENT_AFTER = 5.0
#: Seconds of iteration 0 after which an agent still without a command, but heard saying
#: its start-up status, counts as unfed (``unfed``). More than the agents' default
#: ``neighbour_timeout`` (2 s), after which an agent that has its own inputs acts anyway;
#: in the 61-agent lattice every fed agent answered iteration 0 within 1 s.
UNFED_AFTER = 3.0
#: Seconds from iteration 0's start that the hub waits for an unfed agent (which the
#: launcher replaces) before it holds it, instead of ``command_timeout``: time for the
#: replacement to start, be discovered by every other process and catch up.
START_GRACE = 60.0
#: Seconds during the run after which the hub counts the field as silent (``field_silent``)
#: when it has sent no ground truth of the current iteration, nor of any other. A field
#: that works answers every pose within milliseconds, and the hub sends poses at least every
#: ``command_timeout`` (5 s by default), even with every agent held.
FIELD_SILENT_AFTER = 10.0


class StatusWriter:
    """Appends events to a status file (none when ``path`` is empty)."""

    def __init__(self, path: str | Path | None) -> None:
        self._file: TextIO | None = open(path, "a", encoding="utf-8") if path else None

    def write(self, event: str, **fields: Any) -> None:
        if event not in EVENTS:
            raise ValueError(f"status event {event!r} is not one of {EVENTS}")
        if self._file is None:
            return
        line = json.dumps({"event": event, "time": time.time(), **fields}, allow_nan=False)
        with contextlib.suppress(OSError):  # a full disk must not stop the run: the bag says
            self._file.write(line + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None


class StatusReader:
    """Reads a status file as it grows: :meth:`poll` returns the events added since."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._offset = 0
        #: Every event read so far, in order.
        self.events: list[dict[str, Any]] = []

    def poll(self) -> list[dict[str, Any]]:
        try:
            with self.path.open("rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            return []
        end = data.rfind(b"\n") + 1  # whole lines only
        self._offset += end
        new = [json.loads(line) for line in data[:end].splitlines() if line.strip()]
        self.events += new
        return new

    def skip(self) -> None:
        """Read past the events written so far and forget them: from now on the reader
        sees only newer ones (the launcher's, in a start anew)."""
        self.poll()
        self.events = []

    def last(self, event: str) -> dict[str, Any] | None:
        """The newest event of a kind read so far."""
        return next((e for e in reversed(self.events) if e["event"] == event), None)

    def iteration(self) -> int:
        """The newest iteration reported (``progress`` or ``done``), −1 before any."""
        for e in reversed(self.events):
            if e["event"] in ("progress", "done"):
                return int(e["k"])
        return -1


def read_status(path: str | Path) -> list[dict[str, Any]]:
    """Every event of a status file."""
    reader = StatusReader(path)
    reader.poll()
    return reader.events
