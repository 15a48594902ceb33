"""A comparison's cells as Ray tasks: a local Ray on this machine, or an existing cluster joined by address.

Each cell is one task that asks Ray for ``gpus_per_cell`` GPUs when the comparison runs on CUDA (Ray sets
the task's CUDA_VISIBLE_DEVICES, so the cell's "cuda" is its own GPU) and ``cpus_per_cell`` cores;
Ray also sets OMP_NUM_THREADS to those cores, which the CPU simulator takes as its thread count. A task
whose worker or node dies is run again up to ``retries`` times, and resumes from its checkpoint. Every
task writes its own run folder, so the comparison's folder must be one that every node sees (the
machine's own disk for a local Ray, shared storage on a cluster). Needs the optional extra:
``pip install -e ".[cluster]"``.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .grid import Cell, GridError, GridSettings, run_cell

INSTALL = 'compare --ray needs Ray: pip install -e ".[cluster]"'


@dataclass(frozen=True, kw_only=True)
class RayOptions:
    """address: None for a local Ray on this machine (all its cores and GPUs), else an existing cluster's
    ("auto", "HOST:6379", "ray://HOST:10001"). cpus_per_cell, gpus_per_cell: what each task asks Ray for
    (a fraction of a GPU lets cells share one). retries: how often a task whose worker died runs again."""

    address: str | None = None
    cpus_per_cell: float = 1
    gpus_per_cell: float = 1
    retries: int = 2

    def __post_init__(self):
        if not self.cpus_per_cell > 0:
            raise GridError(f"--cpus-per-cell must be above 0, got {self.cpus_per_cell}")
        if not self.gpus_per_cell > 0:
            raise GridError(f"--gpus-per-cell must be above 0, got {self.gpus_per_cell}")
        if not isinstance(self.retries, int) or self.retries < 0:
            raise GridError(f"--retries must be a non-negative integer, got {self.retries!r}")


def ray_module():
    """``ray``, or the one line that says how to install it."""
    try:
        import ray
    except ImportError:
        raise GridError(INSTALL) from None
    return ray


def cell_device(device: str, options: RayOptions) -> str:
    """The device a task names: Ray hands each task its own GPUs, so "cuda" is all of them (one, usually)."""
    if device == "cpu":
        return "cpu"
    if device in ("cuda", "cuda:all"):
        return "cuda" if options.gpus_per_cell <= 1 else "cuda:all"
    raise GridError(f"--device {device} with --ray: Ray gives each cell its GPU(s); use --device cuda (and "
                    "--gpus-per-cell) or --device cpu")


class Events:
    """A Ray actor that holds what the tasks report until the driver takes it."""

    def __init__(self):
        self.events = []

    def put(self, event: dict):
        self.events.append(event)

    def take(self) -> list[dict]:
        taken, self.events = self.events, []
        return taken


def _cell_task(cell: Cell, settings: GridSettings, device: str, grid: str, events) -> dict:
    # Reported without waiting for the actor: a task blocked in ray.get lends its cores to another task,
    # which would then run beside it on cores it does not have.
    return run_cell(cell, settings, device, progress=False, grid=Path(grid),
                    report=lambda event: events.put.remote(event))


def _check_resources(ray, device: str, options: RayOptions):
    nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    have = {kind: max((r.get(kind, 0) for r in nodes), default=0) for kind in ("CPU", "GPU")}
    if device != "cpu" and have["GPU"] < options.gpus_per_cell:
        found = "no GPU" if not have["GPU"] else f"at most {have['GPU']:g} GPU(s) a node"
        raise GridError(f"the Ray cluster has {found}; a cell asks for {options.gpus_per_cell:g} "
                        "(--gpus-per-cell), or use --device cpu")
    if have["CPU"] < options.cpus_per_cell:
        raise GridError(f"no node of the Ray cluster has {options.cpus_per_cell:g} CPUs (--cpus-per-cell); the "
                        f"largest has {have['CPU']:g}")


@contextmanager
def connect(options: RayOptions, device: str):
    """Ray, started here (and shut down at the end) or joined at ``options.address``, once it is known to
    have room for a cell: a node with the cores and GPUs one asks for. Inside a running Ray (a test's,
    a notebook's), that one."""
    ray = ray_module()
    cell_device(device, options)
    started_here = not ray.is_initialized()
    if started_here:
        if options.address is None:
            # A local Ray serves this machine alone: its services listen on the loopback only, as Ray's do on
            # macOS and Windows, where this switch is off by default.
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
            ray.init(include_dashboard=False, log_to_driver=False, logging_level="warning")
        else:
            ray.init(address=options.address, log_to_driver=False, logging_level="warning")
    try:
        _check_resources(ray, device, options)
        yield ray
    finally:
        if started_here:
            ray.shutdown()


def run_on_ray(cells: list[Cell], settings: GridSettings, device: str, grid: Path, options: RayOptions,
               say=None) -> list[dict]:
    """Run the cells as Ray tasks (inside ``connect``), as many at once as the cluster has room for; returns
    the failures, each {"cell", "folder", "error"}. ``say(event)`` hears each cell start, finish or fail. A
    failed cell does not stop the others."""
    ray = ray_module()
    return _run(ray, cells, settings, cell_device(device, options), grid, options, say or (lambda event: None))


def _run(ray, cells, settings, device, grid, options, say) -> list[dict]:
    events = ray.remote(num_cpus=0)(Events).remote()
    task = ray.remote(_cell_task).options(
        num_cpus=options.cpus_per_cell, num_gpus=options.gpus_per_cell if device != "cpu" else 0,
        max_retries=options.retries, retry_exceptions=False)
    pending = {task.remote(cell, settings, device, str(grid), events): cell for cell in cells}
    failures = []

    def drain():
        for event in ray.get(events.take.remote()):
            say(event)

    try:
        while pending:
            ray.wait(list(pending), num_returns=1, timeout=0.5)
            # The starts first, then every task done by now: a cell starts only once another has made room,
            # so the running count never holds both.
            drain()
            ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0)
            for ref in ready:
                cell = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # the cell raised: its own exception and message
                    cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                    failures.append(_failed(cell, f"{type(cause).__name__}: {cause}", say))
                except ray.exceptions.RayError as exc:  # its worker or node died, more often than --retries
                    failures.append(_failed(cell, f"{type(exc).__name__}: {_first_line(exc)}", say))
                else:
                    say({"event": result["state"], "cell": cell.label, "wall_s": result["wall_s"]})
        drain()
    except KeyboardInterrupt:
        for ref in pending:  # the tasks die with their checkpoints in place; a rerun resumes them
            ray.cancel(ref, force=True)
        raise
    finally:
        ray.kill(events)
    return failures


def _first_line(exc) -> str:
    lines = [line for line in str(exc).splitlines() if line.strip()]
    return lines[0].strip() if lines else "no message"


def _failed(cell: Cell, error: str, say) -> dict:
    say({"event": "failed", "cell": cell.label, "error": error})
    return {"cell": cell.label, "folder": str(cell.folder), "error": error}
