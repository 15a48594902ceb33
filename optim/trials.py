"""A memetic run's trials in worker processes, so that their host work runs side by side.

On a GPU the simulator settles a generation of every trial in about a second, while each trial's own work
(the surrogate, the swaps, the combinations) takes about as long again, one trial after another: a
five-trial run spent 6.4 of its 7.4 s a generation on the host. Here each worker process owns some of the
trials. Each generation it proposes their children and absorbs their scores. The main process keeps the
simulator, the batch and the whole state (for checkpoints, logs and results): each worker answers ``absorb``
with its trials' new states, which are written into it.

A trial's work depends only on its own state and random stream (trial t of a run is trial 0 of a one-trial
run with ``first_trial`` + t), so a run with workers ends exactly as one without them. A test checks it.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
import weakref
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

BLAS_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# What a trial's state holds per trial (the rest, generation, evaluations and history, is the run's).
PER_TRIAL = ("pool", "pool_errors", "pool_tops", "best_genomes", "best_errors", "best_tops", "successes", "uses",
             "stall", "rngs", "memo", "data", "changes", "restarts", "start_best")


@contextmanager
def one_blas_thread():
    """Processes started inside take one BLAS thread each (the variables are restored after)."""
    saved = {k: os.environ.get(k) for k in BLAS_THREADS}
    os.environ.update({k: "1" for k in BLAS_THREADS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class TrialError(RuntimeError):
    """A worker failed or died; the message says which trials it had and why."""


def auto_workers(trials: int, device: str) -> int:
    """Worker processes for a run of ``trials`` trials: on a GPU one per trial, up to the cores less one (the
    main process keeps one for the simulator's launches). On the CPU none, since the CPU simulator takes every
    core already. None inside a daemon process, which may not start processes of its own."""
    if trials < 2 or not str(device).startswith("cuda") or multiprocessing.current_process().daemon:
        return 1
    return max(1, min(trials, (os.cpu_count() or 2) - 1))


def trial_state(state, t: int):
    """Trial t of a run's state as the state of a one-trial run (the same arrays, not copies)."""
    fields = {}
    for name in PER_TRIAL:
        value = getattr(state, name, None)
        if value is None:
            fields[name] = None
        elif isinstance(value, np.ndarray):
            fields[name] = value[t:t + 1]
        else:
            fields[name] = [value[t]]
    return replace(state, history=[], pending=None, **fields)


def put_trial(state, t: int, sub):
    """Write a one-trial state back as trial t of the run's state."""
    for name in PER_TRIAL:
        value = getattr(sub, name, None)
        if value is None:
            continue
        if getattr(state, name, None) is None:  # a list the run's state makes on first use
            setattr(state, name, [None] * len(state.best_errors))
        target = getattr(state, name)
        target[t] = value[0]


def _serve(conn, config, given, target, spec, align, trials):
    """A worker: the one-trial searches of ``trials`` (the run's trial indices), answering the main process;
    given: the searches' (initial, later) designs."""
    from .evaluate import Evaluator
    from .memetic import Memetic

    initial, later = given
    searches = [Memetic(replace(config, trials=1, first_trial=config.first_trial + t), initial=initial, later=later)
                for t in trials]
    evaluator = Evaluator(target, spec, align=align)
    n = spec.diameter_voxels
    states = [None] * len(trials)
    while True:
        try:
            name, arg = conn.recv()
        except EOFError:  # the main process is gone
            return
        if name == "close":
            return
        try:
            if name == "load":
                states = list(arg)
                answer = None
            elif name == "propose":
                answer = [m.propose(st, evaluator) for m, st in zip(searches, states)]
            else:  # absorb: each trial's Scores
                states = [m.absorb(st, scores, n) for m, st, scores in zip(searches, states, arg)]
                for st in states:
                    st.history.clear()  # the run's history is the main process's
                answer = states
        except Exception:
            conn.send(("error", traceback.format_exc()))
        else:
            conn.send(("ok", answer))


class TrialWorkers:
    """Worker processes that own a run's trials, contiguous shares of them, in the run's trial order."""

    def __init__(self, config, given, evaluator, workers: int):
        trials = config.trials
        self.shares = [[int(t) for t in s] for s in np.array_split(np.arange(trials), min(workers, trials)) if len(s)]
        context = multiprocessing.get_context("spawn")
        self.conns, self.processes = [], []
        with one_blas_thread():  # each worker takes a core
            for share in self.shares:
                mine, theirs = context.Pipe()
                process = context.Process(target=_serve, daemon=True, args=(
                    theirs, config, given, evaluator.target, evaluator.spec, evaluator.align, share))
                process.start()
                self.conns.append(mine)
                self.processes.append(process)
        self.synced = (None, None)  # (a weak reference to the state the workers hold, its generation)

    def _died(self, i: int) -> TrialError:
        process = self.processes[i]
        process.join(timeout=1)
        return TrialError(f"the worker process of trials {self.shares[i]} died (exit code {process.exitcode}); its "
                          "error is on stderr above. The workers are spawned, so they import the script that started "
                          "the run: a script must start it under `if __name__ == \"__main__\":`")

    def _ask(self, name: str, args: list) -> list:
        for i, (conn, arg) in enumerate(zip(self.conns, args)):
            try:
                conn.send((name, arg))  # every worker asked before any answer is awaited, so they work at once
            except (BrokenPipeError, OSError):
                raise self._died(i) from None
        answers = []
        for i, (share, conn) in enumerate(zip(self.shares, self.conns)):
            try:
                kind, value = conn.recv()
            except (EOFError, OSError):
                raise self._died(i) from None
            if kind == "error":
                raise TrialError(f"the worker process of trials {share} failed:\n{value}")
            answers.append(value)
        return answers

    def propose(self, state) -> list[np.ndarray]:
        """Each trial's children, in trial order; the workers first take the state if it is not theirs."""
        held, generation = self.synced
        if held is None or held() is not state or generation != state.generation:
            self._ask("load", [[trial_state(state, t) for t in share] for share in self.shares])
        return [kids for answer in self._ask("propose", [()] * len(self.shares)) for kids in answer]

    def absorb(self, state, parts: list):
        """parts: each trial's Scores; the trials' new states are written into ``state``."""
        at, args = 0, []
        for share in self.shares:
            args.append(parts[at:at + len(share)])
            at += len(share)
        for share, subs in zip(self.shares, self._ask("absorb", args)):
            for t, sub in zip(share, subs):
                put_trial(state, t, sub)
        self.synced = (weakref.ref(state), state.generation + 1)  # the caller's _finish counts the generation

    def close(self):
        for conn in self.conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for process in self.processes:
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
        self.conns, self.processes = [], []
