"""A small process supervisor: starts the graph's node processes, watches and stops them, and
the ROS environment they run in."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from multicam_drive.graph.specs import NodeSpec


def ros_env(base: dict | None = None, domain_id: int | None = None) -> dict:
    """Environment for node processes: DDS on loopback, a ROS_DOMAIN_ID (the caller's, else
    ``domain_id``, else a random one in 1..100), MUJOCO_GL=egl, unbuffered output."""
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') \
        or 'LOCALHOST'
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(domain_id if domain_id is not None
                                   else 1 + (os.getpid() * 7919 + time.time_ns()) % 100)
    env.setdefault('MUJOCO_GL', 'egl')
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('OMP_NUM_THREADS', '1')
    return env


class StartError(RuntimeError):
    """A node could not be started or died; names it."""

    def __init__(self, name: str, message: str):
        super().__init__(f'{name}: {message}')
        self.name = name


def rss_mb(pid: int) -> float | None:
    """Resident set size (VmRSS) of a live process in MiB, from /proc."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


class ProcessGroup:
    """Start node processes (output to ``log_dir/<name>.log``), watch them, stop them."""

    def __init__(self, log_dir: str | Path, env: dict | None = None,
                 bin_dir: str | Path | None = None):
        self.log_dir = Path(log_dir)
        self.env = ros_env() if env is None else env
        self.bin_dir = Path(sys.executable).parent if bin_dir is None else Path(bin_dir)
        self.procs: dict[str, subprocess.Popen] = {}
        self.specs: dict[str, NodeSpec] = {}
        self.rss: dict[str, float] = {}
        self._logs = {}

    def log_path(self, name: str) -> Path:
        return self.log_dir / (name.replace('/', '_') + '.log')

    def start(self, spec: NodeSpec) -> subprocess.Popen:
        argv = spec.argv(self.bin_dir)
        if not Path(argv[0]).exists():
            raise StartError(spec.name, f'console script {spec.script!r} is not installed '
                             f'({argv[0]} missing; pip install -e . ?)')
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path(spec.name), 'wb')  # noqa: SIM115 - closed in stop()
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                stdin=subprocess.DEVNULL)
        self.procs[spec.name], self.specs[spec.name], self._logs[spec.name] = proc, spec, log
        return proc

    def exited(self) -> dict[str, int]:
        """Processes that have ended: name -> return code."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def unexpected_exit(self, expected: tuple[str, ...] = ()) -> tuple[str, int] | None:
        """The first process that ended other than those ``expected`` to: (name, code)."""
        return next(((n, rc) for n, rc in self.exited().items() if n not in expected), None)

    def sample_rss(self) -> None:
        """Record each live process's current VmRSS (kept after it exits)."""
        for n, p in self.procs.items():
            if p.poll() is None:
                v = rss_mb(p.pid)
                if v is not None:
                    self.rss[n] = round(v, 1)

    def tail(self, name: str, lines: int = 8) -> str:
        try:
            text = self.log_path(name).read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.rstrip().splitlines()[-lines:])

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT to every live process, SIGKILL to those still running after ``timeout``."""
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for p in self.procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for log in self._logs.values():
            log.close()
        return {n: p.returncode for n, p in self.procs.items()}
