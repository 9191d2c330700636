"""CPU time of a process tree from /proc (Linux): what each process of a graph spent over a
window, for tests that compare one node's cost with the rest of the graph's. On a loaded
machine CPU seconds stay what the work costs, where wall-clock rates follow the CPU share a
run happened to get."""
from __future__ import annotations

import os
import threading
import time

CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, utime + stime in seconds) of ``pid``, None once it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            data = f.read()
    except OSError:
        return None
    fields = data[data.rindex(')') + 2:].split()   # after 'pid (comm) '
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def _cmdline(pid: int) -> str:
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read().replace(b'\0', b' ').decode(errors='replace')
    except OSError:
        return ''


class TreeCpu:
    """Samples every ``period`` s the CPU seconds of ``root`` and all its descendants, keeping
    each process's newest reading (a process that exits keeps what it had at the last
    sample). ``mark()`` starts the window; ``since_mark()`` is {pid: (cmdline, CPU seconds
    since the mark)}, a process born after the mark counted from zero."""

    def __init__(self, root: int, period: float = 0.1):
        self.root, self.period = root, period
        self.last: dict[int, float] = {}
        self.names: dict[int, str] = {}
        self.base: dict[int, float] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        parents = {}
        times = {}
        for d in os.listdir('/proc'):
            if d.isdigit() and (st := _stat(int(d))) is not None:
                parents[int(d)], times[int(d)] = st
        tree, grew = {self.root}, True
        while grew:
            more = {p for p, pp in parents.items() if pp in tree} - tree
            tree |= more
            grew = bool(more)
        for pid in tree & set(times):
            # read again every sample: a child caught between fork and exec still shows its
            # parent's command line (the live view's node once read as the demo itself)
            if name := _cmdline(pid):
                self.names[pid] = name
            self.last[pid] = times[pid]

    def _run(self) -> None:
        while not self._stop.is_set():
            self._sample()
            time.sleep(self.period)

    def mark(self) -> None:
        self._sample()
        self.base = dict(self.last)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def since_mark(self) -> dict[int, tuple[str, float]]:
        base = self.base or {}
        return {pid: (self.names.get(pid, ''), t - base.get(pid, 0.0))
                for pid, t in self.last.items()}
