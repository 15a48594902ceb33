"""The batched relaxation: one set of kernel launches advances every sheet of a SheetModel.

On CUDA the ``check_every`` steps between two host checks are captured once as a CUDA graph and replayed.
Each sheet stops on its own (settled, diverged, or at the step cap) while the others go on.
"""

from __future__ import annotations

import functools
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import warp as wp

from . import kernels
from .model import SheetModel
from .spec import RelaxConfig

# Threads per block of the force kernel on CUDA: a block's partial sums are one entry of Relaxer.sums.
BLOCK = 128
# Threads per sheet of the control kernel on CUDA: they share out the reduction of the block sums.
CONTROL_BLOCK = 32
# Steps per captured CUDA graph (at most; a divisor of check_every).
GRAPH_STEPS = 50


@dataclass
class SheetState:
    """Per-step arrays of a batch (B sheets, V voxels). Velocities are in the relaxation's scaled time."""

    disp: wp.array  # vec3d (B, V), metres from the rest lattice
    rot: wp.array  # quat (B, V)
    vel: wp.array  # vec3 (B, V)
    omega: wp.array  # vec3 (B, V), world axes

    @classmethod
    def rest(cls, batch: int, voxels: int, device: str) -> SheetState:
        q = np.zeros((batch, voxels, 4), dtype=np.float32)
        q[..., 3] = 1.0
        return cls(
            disp=wp.zeros((batch, voxels), dtype=wp.vec3d, device=device),
            rot=wp.array(q, dtype=wp.quat, device=device),
            vel=wp.zeros((batch, voxels), dtype=wp.vec3, device=device),
            omega=wp.zeros((batch, voxels), dtype=wp.vec3, device=device),
        )


@dataclass
class RelaxOutcome:
    """Host copies after relaxation. positions: float64 (B, V, 3) metres; the rest (B,)."""

    positions: np.ndarray
    converged: np.ndarray
    diverged: np.ndarray
    steps: np.ndarray
    residual: np.ndarray


class Relaxer:
    """Owns the scratch and control arrays for one model and runs the step loop."""

    def __init__(self, model: SheetModel, config: RelaxConfig = RelaxConfig()):
        self.model = model
        self.config = config
        dev = model.device
        B, V = model.batch, model.grid.voxel_count
        # On the CPU every voxel is its own block (Warp's CPU tiles are one thread wide).
        self.block = BLOCK if self.cuda else 1
        self.threads = -(-V // self.block) * self.block
        self.state = SheetState.rest(B, V, dev)
        vec = lambda shape: wp.zeros(shape, dtype=wp.vec3, device=dev)  # noqa: E731
        flt = lambda shape, value=0.0: wp.full(shape, value, dtype=float, device=dev)  # noqa: E731
        itg = lambda shape: wp.zeros(shape, dtype=wp.int32, device=dev)  # noqa: E731
        self.force, self.moment = vec((B, V)), vec((B, V))
        # The CPU step's per-bond scratch (pull, low-end and high-end moments, (B, V, 3) each); kept here so
        # that the recorded launches never outlive the arrays they point at.
        self.bonds = [] if self.cuda else [wp.zeros((B, V, 3), dtype=wp.vec3, device=dev) for _ in range(3)]
        self.sums = wp.zeros((B, self.threads // self.block), dtype=wp.vec4, device=dev)
        fire = config.method == "fire"
        self.dt = flt(B, config.dt_start if fire else config.dt_max)
        self.alpha = flt(B, config.fire_alpha_start if fire else 0.0)
        self.mix = flt(B)
        self.quench = itg(B)
        self.positive_steps = itg(B)
        self.calm_steps = itg(B)
        self.steps = itg(B)
        self.actuation = flt(B)
        self.residual = flt(B, np.inf)
        self.overstrained = itg(B)
        self.done, self.converged, self.diverged = itg(B), itg(B), itg(B)
        self._launches = self._record_step()
        self._graph = None

    def _record_step(self) -> list:
        """The step's launches (three on CUDA, four on the CPU), recorded once: replaying them skips Warp's
        per-call argument packing. The CPU evaluates each bond once into scratch and then adds up each voxel's
        bonds (``bond_loads``, ``voxel_sums``); CUDA evaluates each bond from both ends (``voxel_loads``)."""
        m, s, c = self.model, self.state, self.config
        B, V, dev = m.batch, m.grid.voxel_count, m.device
        if self.cuda:
            loads = [wp.launch(kernels.voxel_loads, dim=(B, self.threads), block_dim=self.block, device=dev, inputs=[
                s.disp, s.rot, s.vel, s.omega, m.voxel_nbr, m.modulus, m.growth, m.mass, m.inertia, self.actuation,
                m.voxel_size_m, V, c.divergence_strain, c.motion_weight, self.done], outputs=[
                self.force, self.moment, self.sums, self.overstrained], record_cmd=True)]
        else:
            loads = [
                wp.launch(kernels.bond_loads, dim=(B, V), device=dev, inputs=[
                    s.disp, s.rot, m.voxel_nbr, m.modulus, m.growth, self.actuation, m.voxel_size_m,
                    c.divergence_strain, self.done], outputs=[*self.bonds, self.overstrained], record_cmd=True),
                wp.launch(kernels.voxel_sums, dim=(B, V), device=dev, inputs=[
                    *self.bonds, s.vel, s.omega, m.voxel_nbr, m.mass, m.inertia, m.voxel_size_m, c.motion_weight,
                    self.done], outputs=[self.force, self.moment, self.sums], record_cmd=True),
            ]
        control_kernel = kernels.fire_control_blocks if self.block > 1 else kernels.fire_control_voxels
        lanes = CONTROL_BLOCK if self.block > 1 else 1
        control = wp.launch(control_kernel, dim=(B, lanes), block_dim=lanes, device=dev, inputs=[
            self.sums, self.overstrained, c.ramp_steps, c.max_steps, c.tolerance, c.settle_steps, c.dt_max, c.dt_min,
            c.fire_alpha_start, c.fire_alpha_decay, c.fire_dt_grow, c.fire_dt_shrink, c.fire_delay_steps,
            int(c.method == "fire")], outputs=[
            self.dt, self.alpha, self.positive_steps, self.calm_steps, self.mix, self.quench, self.steps,
            self.actuation, self.residual, self.done, self.converged, self.diverged], record_cmd=True)
        damping = c.damping if c.method == "damped" else 0.0
        backtrack = c.fire_backtrack if c.method == "fire" else 0.0
        move = wp.launch(kernels.integrate, dim=(B, V), device=dev, inputs=[
            self.force, self.moment, m.mass, m.inertia, self.dt, self.alpha, self.mix, self.quench, damping,
            backtrack, self.done], outputs=[s.disp, s.rot, s.vel, s.omega], record_cmd=True)
        return [*loads, control, move]

    def _step(self):
        for launch in self._launches:
            launch.launch()

    @property
    def cuda(self) -> bool:
        return wp.get_device(self.model.device).is_cuda

    @property
    def checks(self) -> int:
        return -(-(self.config.max_steps + 1) // self.config.check_every)

    def _chunk(self):
        """Queue ``check_every`` steps (on CUDA as graph launches; it returns before they have run)."""
        every = self.config.check_every
        if not self.cuda:
            for _ in range(every):
                self._step()
            return
        if self._graph is None:
            # A short graph replayed a few times costs less to capture (every batch captures its own).
            length = max(k for k in range(1, min(every, GRAPH_STEPS) + 1) if every % k == 0)
            with wp.ScopedCapture(device=self.model.device) as capture:
                for _ in range(length):
                    self._step()
            self._graph, self._replays = capture.graph, every // length
        for _ in range(self._replays):
            wp.capture_launch(self._graph)

    def _sheets_done(self) -> int:
        return int(self.done.numpy().sum())

    def run(self, progress=None) -> RelaxOutcome:
        """Step until every sheet is done. ``progress(steps_done, sheets_done)`` is called after each check."""
        with wp.ScopedDevice(self.model.device):
            for k in range(self.checks):
                self._chunk()
                done = self._sheets_done()
                if progress is not None:
                    progress((k + 1) * self.config.check_every, done)
                if done == self.model.batch:
                    break
        return self.outcome()

    def outcome(self) -> RelaxOutcome:
        rest = self.model.grid.rest_positions(self.model.voxel_size_m)
        positions = rest[None] + self.state.disp.numpy().astype(np.float64)
        diverged = self.diverged.numpy().astype(bool)
        positions[diverged] = np.nan
        return RelaxOutcome(
            positions=positions,
            converged=self.converged.numpy().astype(bool),
            diverged=diverged,
            steps=self.steps.numpy().astype(np.int64),
            residual=self.residual.numpy().astype(np.float64),
        )


def relax(relaxers: list[Relaxer], progress=None) -> list[RelaxOutcome]:
    """Run several relaxers (the shards of one batch) at once; ``progress(steps, sheets_done)`` as in run().

    CUDA shards are driven from this thread: each check queues every unfinished shard's graph before
    waiting on any, so shards on different devices run side by side. CPU shards get a thread each (Warp's
    CPU kernels run on the calling thread and release the GIL while they run).
    """
    lock = threading.Lock()
    done_by_shard = [0] * len(relaxers)

    def report(shard: int, steps: int, done: int):
        if progress is None:
            return
        with lock:
            done_by_shard[shard] = done
            progress(steps, sum(done_by_shard))

    cpu = [k for k, r in enumerate(relaxers) if not r.cuda]
    cuda = [k for k, r in enumerate(relaxers) if r.cuda]
    with ThreadPoolExecutor(max_workers=max(len(cpu), 1)) as pool:
        futures = {k: pool.submit(relaxers[k].run, functools.partial(report, k)) for k in cpu}
        active = list(cuda)
        for check in range(max((relaxers[k].checks for k in cuda), default=0)):
            for k in active:
                with wp.ScopedDevice(relaxers[k].model.device):
                    relaxers[k]._chunk()
            for k in list(active):
                done = relaxers[k]._sheets_done()
                report(k, (check + 1) * relaxers[k].config.check_every, done)
                if done == relaxers[k].model.batch or check + 1 >= relaxers[k].checks:
                    active.remove(k)
            if not active:
                break
        outcomes = {k: relaxers[k].outcome() for k in cuda}
        outcomes.update({k: f.result() for k, f in futures.items()})
    return [outcomes[k] for k in range(len(relaxers))]
