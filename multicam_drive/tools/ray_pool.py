"""``--ray ADDRESS``: `evaluate` episodes and `dataset` shards as Ray tasks on a cluster.

The driver (the machine that runs the command) keeps its own bookkeeping exactly as on the
local pool: `evaluate`'s threads still hand each episode a ROS_DOMAIN_ID from the one queue
(so two graphs running at the same time never share a domain, on one machine or many), skip
what ``--resume`` / ``--reuse`` already hold, retry once and write the report. Only the
work moves: a task runs the episode (or records the shard) in a temporary folder on
whichever worker Ray picks, and returns every file it wrote; the driver writes them where
the local pool would have (``OUT/episodes/<id>/...``, ``OUT/shard_*.npz``). No shared file
system is needed; every worker needs the same install (the package, its venv, the weights).

``ADDRESS``: ``auto`` (the cluster this machine joined with ``ray start``), ``local`` (a
Ray instance started here for this command), or a cluster address (``ray://host:10001`` or
``host:6379``). A process that already called ``ray.init`` (a test) is used as it is.
Without ``--ray`` nothing here is imported, and neither is Ray.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

POLL_S = 0.5          # how often a waiting driver thread looks at the interrupt flag


class RayError(RuntimeError):
    """Ray is missing or the cluster cannot be reached (one line)."""


def connect(address: str):
    """The ``ray`` module, connected to ``address`` (see the module docstring)."""
    try:
        import ray
    except ImportError:
        raise RayError('--ray needs Ray: pip install ray==2.61.0 (requirements.txt)') from None
    if not ray.is_initialized():
        try:
            if address == 'local':
                ray.init(include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise RayError(f'--ray {address}: cannot connect: {first}') from None
    return ray


def cluster_cpus(ray) -> int:
    """CPUs the cluster offers (what ``--workers`` defaults to with ``--ray``)."""
    return max(1, int(ray.cluster_resources().get('CPU', 1)))


def _files_under(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob('*'))
            if p.is_file()}


def _write_files(root: Path, files: dict[str, bytes]) -> None:
    for rel, data in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


# ------------------------------------------------------------------ evaluate

def _episode_task(run_episode, episode_error, cfg: dict, params_text: str | None,
                  domain_id: int, timeout_s: float) -> dict:
    """On a worker: ``run_episode`` (tools.evaluate's, passed in: this module imports
    neither caller) in a temporary folder; its metrics (or the error) and files."""
    from multicam_drive import graph

    with tempfile.TemporaryDirectory(prefix='multicam_drive_episode_') as tmp:
        work = Path(tmp) / 'episode'
        config = graph.EvalConfig(**cfg)
        config = replace(config, metrics_path=str(work / 'metrics.jsonl'),
                         trajectory_path=str(work / 'trajectory.json') if cfg['trajectory_path']
                         else '')
        if params_text is not None:
            params = Path(tmp) / 'params.ros.yaml'
            params.write_text(params_text)
            config = replace(config, params_file=str(params))
        try:
            metrics = run_episode(config, work, domain_id, timeout_s)
            error = None
        except episode_error as exc:
            metrics, error = None, str(exc)
        return {'metrics': metrics, 'error': error, 'host': os.uname().nodename,
                'files': _files_under(work) if work.is_dir() else {}}


class EpisodeRunner:
    """``run_episode(cfg, work, domain_id, timeout_s)`` with the same signature, run as a
    Ray task (``num_cpus`` each); it raises ``episode_error`` as the local one does."""

    def __init__(self, ray, num_cpus: float, stopping, run_episode, episode_error):
        self.ray = ray
        self.stopping = stopping
        self.run_episode, self.error = run_episode, episode_error
        self.task = ray.remote(num_cpus=num_cpus, max_retries=0)(_episode_task)

    def __call__(self, cfg, work: Path, domain_id: int, timeout_s: float) -> dict:
        params_text = Path(cfg.params_file).read_text() if cfg.params_file else None
        ref = self.task.remote(self.run_episode, self.error, asdict(cfg), params_text,
                               domain_id, timeout_s)
        while not self.ray.wait([ref], timeout=POLL_S)[0]:
            if self.stopping.is_set():
                self.ray.cancel(ref)          # KeyboardInterrupt in the task: its graph stops
                raise self.error('interrupted')
        out = self.ray.get(ref)
        work.mkdir(parents=True, exist_ok=True)
        for name in ('metrics.jsonl', 'trajectory.json', 'result.json'):
            (work / name).unlink(missing_ok=True)
        _write_files(work, out['files'])
        if out['error'] is not None:
            raise self.error(f"{out['error']} (on {out['host']})")
        m = out['metrics']
        # the paths the local pool writes: this machine's copy of the worker's files
        m['trajectory'] = str(work / 'trajectory.json') \
            if (work / 'trajectory.json').is_file() else None
        m['ray_host'] = out['host']
        (work / 'result.json').write_text(json.dumps(m) + '\n')
        return m


# ------------------------------------------------------------------ dataset

def _shard_task(record_shard, job: dict) -> dict:
    """On a worker: ``record_shard`` (sim.dataset's, passed in) into a temporary file; its
    summary and bytes."""
    with tempfile.TemporaryDirectory(prefix='multicam_drive_shard_') as tmp:
        path = Path(tmp) / job['file']
        result = record_shard(dict(job, path=str(path)))
        return {'result': result, 'data': path.read_bytes()}


def map_shards(ray, record_shard, jobs: list[dict], num_cpus: float = 1.0):
    """Yield ``record_shard(job)``'s result per job as shards finish, each shard's file
    written to its ``job['path']`` on this machine."""
    task = ray.remote(num_cpus=num_cpus, max_retries=1)(_shard_task)
    pending = {task.remote(record_shard, job): job for job in jobs}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            job = pending.pop(ref)
            out = ray.get(ref)
            Path(job['path']).write_bytes(out['data'])
            yield out['result']
