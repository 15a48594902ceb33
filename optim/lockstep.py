"""Many memetic searches stepped in lockstep: each generation, every search proposes its children, all of
them are simulated in one batch, and each search scores its own slice. A search's errors do not depend on
what shares its batch. The searches' host work (the surrogate, the swaps, the combinations) may run in worker
processes while the main process keeps the GPU. Used by ``optim.distill`` and the studies in bench/.

A search is a dict: {"config": MemeticConfig, "budget": sheets, "top": (n, n) target, metres, "align": as
``Evaluator``'s, optionally "initial": designs its first generation starts from, and "later": those of its
restarts}; other keys are the caller's.
"""

from __future__ import annotations

import multiprocessing
import os
import time

import numpy as np

from sim import RelaxConfig, SheetSpec, simulate

from . import surrogate
from .evaluate import Evaluator, genome_to_pattern
from .memetic import Memetic
from .trials import one_blas_thread


def generation(groups: list, n: int, device: str, timing: dict, relax: RelaxConfig = RelaxConfig()) -> int | None:
    """One generation of every search: the sheets simulated, or None once every search's budget is spent.
    timing["sim_s"] gains the simulator's share."""
    batches = [kids for got in call_all(groups, "propose") for kids in got]  # None: its budget is spent
    if all(kids is None for kids in batches):
        return None
    # Searches may differ in fibers per face, so the batch is built from patterns, not one genome array.
    patterns = [genome_to_pattern(g) for kids in batches if kids is not None for g in kids]
    t1 = time.perf_counter()
    result = simulate(patterns, spec=SheetSpec(diameter_voxels=n), config=relax, device=device)
    timing["sim_s"] = timing.get("sim_s", 0.0) + time.perf_counter() - t1
    at, parts = 0, []
    for kids in batches:
        if kids is None:
            parts.append(None)
            continue
        part = slice(at, at + len(kids))
        at += len(kids)
        parts.append((result.top[part], result.converged[part], result.diverged[part]))
    shares = []
    for g in groups:
        shares.append((parts[:len(g)],))
        parts = parts[len(g):]
    call_all(groups, "absorb", shares)
    return len(patterns)


class Group:
    """Some of the searches, stepped together: propose, then absorb their simulated sheets. states: the
    searches' ``MemeticState``s from ``snapshot`` to go on from (a resumed run), else each starts afresh."""

    def __init__(self, searches: list[dict], n: int, run_length: float | None = None, states: list | None = None):
        if run_length is not None:  # set here, so that a worker process sets it for its own searches too
            surrogate.RUN_LENGTH = run_length
        spec = SheetSpec(diameter_voxels=n)
        self.n = n
        self.budgets = [s["budget"] for s in searches]
        self.items = [(Memetic(s["config"], initial=s.get("initial"), later=s.get("later")),
                       Evaluator(s["top"], spec, align=s["align"])) for s in searches]
        if states is None:
            self.states = [m.start_state(e) for m, e in self.items]
        else:
            self.states = list(states)
            for (_, e), st in zip(self.items, self.states):
                e.evaluations = st.evaluations

    def __len__(self):
        return len(self.items)

    def propose(self) -> list:
        """Each search's next designs, or None once another generation would pass the budget."""
        return [m.propose(st, e) if st.evaluations + m.new_per_generation <= budget else None
                for (m, e), st, budget in zip(self.items, self.states, self.budgets)]

    def absorb(self, parts: list):
        """parts: per search, None or its sheets' (tops, converged, diverged)."""
        for (m, e), st, part in zip(self.items, self.states, parts):
            if part is not None:
                m.absorb(st, e.score(*part), self.n)

    def snapshot(self) -> list:
        """The searches' states, between two generations: what a checkpoint keeps."""
        return self.states

    def designs(self, count: int) -> list:
        """Per search, up to ``count`` distinct designs (j, 2, k, 4): its best, then its pool's by rank."""
        from .memetic import design_key

        out = []
        for st in self.states:
            found, keys = [], set()
            for g in [st.best_genomes[0], *st.pool[0]]:
                key = design_key(g, self.n)
                if key not in keys and len(found) < count:
                    found.append(g)
                    keys.add(key)
            out.append(np.stack(found))
        return out

    def best_errors(self) -> list:
        """Each search's best error so far (what a progress line needs, without ``results``' histories)."""
        return [float(st.best_errors[0]) for st in self.states]

    def results(self) -> list:
        return [(st.history, float(st.best_errors[0]), st.evaluations, st.best_genomes[0].tolist())
                for st in self.states]

    def restarts(self) -> list[int]:
        """How often each search's pool started afresh."""
        return [0 if st.restarts is None else int(st.restarts[0]) for st in self.states]

    def close(self):
        pass


def serve(conn, searches, n, run_length, states):
    """A worker process: owns a Group and answers the main process's calls on conn."""
    group = Group(searches, n, run_length, states)
    while True:
        name, arg = conn.recv()
        if name == "close":
            return
        conn.send(getattr(group, name)(*arg))


class Remote:
    """A Group in a worker process, so the searches' host work (the surrogate above all) runs in parallel
    while the main process keeps the GPU."""

    def __init__(self, context, searches, n, run_length, states=None):
        self.size = len(searches)
        self.conn, theirs = context.Pipe()
        self.process = context.Process(target=serve, args=(theirs, searches, n, run_length, states), daemon=True)
        self.process.start()

    def __len__(self):
        return self.size

    def close(self):
        try:
            self.conn.send(("close", ()))
        except OSError:  # the worker is gone already (its own error is the one to show)
            pass
        self.process.join()


def call_all(groups: list, name: str, args: list | None = None) -> list:
    """Each group's ``name(*args[i])``: every worker is asked before any answer is awaited, so they work at
    once (an in-process Group works while they do)."""
    args = args or [()] * len(groups)
    for g, a in zip(groups, args):
        if isinstance(g, Remote):
            g.conn.send((name, a))
    return [g.conn.recv() if isinstance(g, Remote) else getattr(g, name)(*a) for g, a in zip(groups, args)]


def worker_count(requested: int, searches: int) -> int:
    """Worker processes for ``searches`` searches: ``requested`` (0 or 1: in-process), or with -1 the cores
    less two (the main process and the simulator keep theirs); never more than the searches."""
    return min(requested if requested >= 0 else max(1, (os.cpu_count() or 2) - 2), searches)


def start_groups(searches, workers, n, run_length=None, states=None) -> list:
    """One in-process Group for workers <= 1, else one worker process per share of the searches; states: as
    ``Group``'s, one per search."""
    if workers <= 1:
        return [Group(searches, n, run_length, states)]
    context = multiprocessing.get_context("spawn")
    # Contiguous shares keep the rows in the searches' order.
    shares, at = [], 0
    for i in range(workers):
        size = len(searches) // workers + (i < len(searches) % workers)
        shares.append((searches[at:at + size], None if states is None else states[at:at + size]))
        at += size
    with one_blas_thread():  # the workers already take a core each
        return [Remote(context, share, n, run_length, saved) for share, saved in shares]


def snapshot(groups: list) -> list:
    """Every search's state, in the searches' order."""
    return [st for got in call_all(groups, "snapshot") for st in got]
