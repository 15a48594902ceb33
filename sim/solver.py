"""The batched relaxation: one set of kernel launches advances every sheet of a SheetModel.

On CUDA the ``check_every`` steps between two host checks are captured once as a CUDA graph and replayed.
Each sheet stops on its own (settled, diverged, or at the step cap) while the others go on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import kernels
from .model import SheetModel
from .spec import RelaxConfig


@dataclass
class SheetState:
    """Per-step arrays of a batch (B sheets, V voxels). Velocities are in the relaxation's scaled time."""

    disp: wp.array  # vec3d (B, V), metres from the rest lattice
    rot: wp.array  # quat (B, V)
    vel: wp.array  # vec3 (B, V)
    omega: wp.array  # vec3 (B, V), world axes

    @classmethod
    def rest(cls, batch: int, voxels: int, device: str) -> "SheetState":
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
        B, V, nb = model.batch, model.grid.voxel_count, model.grid.bond_count
        self.chunks = min(V, 128 if wp.get_device(dev).is_cuda else 4)
        self.state = SheetState.rest(B, V, dev)
        vec = lambda shape: wp.zeros(shape, dtype=wp.vec3, device=dev)  # noqa: E731
        flt = lambda shape, value=0.0: wp.full(shape, value, dtype=float, device=dev)  # noqa: E731
        itg = lambda shape: wp.zeros(shape, dtype=wp.int32, device=dev)  # noqa: E731
        self.f_neg, self.m_neg, self.m_pos = vec((B, nb)), vec((B, nb)), vec((B, nb))
        self.force, self.moment = vec((B, V)), vec((B, V))
        R = self.chunks
        self.power, self.kinetic, self.drive, self.res_parts = flt((B, R)), flt((B, R)), flt((B, R)), flt((B, R))
        fire = config.method == "fire"
        self.dt = flt(B, config.dt_start if fire else config.dt_max)
        self.alpha = flt(B, config.fire_alpha_start if fire else 0.0)
        self.mix = flt(B)
        self.quench = itg(B)
        self.positive_steps = itg(B)
        self.steps = itg(B)
        self.actuation = flt(B)
        self.residual = flt(B, np.inf)
        self.overstrained = itg(B)
        self.done, self.converged, self.diverged = itg(B), itg(B), itg(B)
        self._graph = None

    def _step(self):
        m, s, c = self.model, self.state, self.config
        B, V, nb, R = m.batch, m.grid.voxel_count, m.grid.bond_count, self.chunks
        dev = m.device
        wp.launch(kernels.bond_forces, dim=(B, nb), device=dev, inputs=[
            s.disp, s.rot, m.bond_neg, m.bond_pos, m.bond_axis, m.bond_modulus, m.growth, self.actuation,
            m.voxel_size_m, c.divergence_strain, self.done], outputs=[self.f_neg, self.m_neg, self.m_pos,
                                                                      self.overstrained])
        wp.launch(kernels.gather_forces, dim=(B, V), device=dev, inputs=[
            m.voxel_bond, m.voxel_side, self.f_neg, self.m_neg, self.m_pos, self.done],
            outputs=[self.force, self.moment])
        wp.launch(kernels.partial_sums, dim=(B, R), device=dev, inputs=[
            self.force, self.moment, s.vel, s.omega, m.mass, m.inertia, m.voxel_size_m, V, R, self.done],
            outputs=[self.power, self.kinetic, self.drive, self.res_parts])
        wp.launch(kernels.fire_control, dim=B, device=dev, inputs=[
            self.power, self.kinetic, self.drive, self.res_parts, self.overstrained, R, c.ramp_steps, c.max_steps,
            c.tolerance, c.dt_max, c.dt_min, c.fire_alpha_start, c.fire_alpha_decay, c.fire_dt_grow,
            c.fire_dt_shrink, c.fire_delay_steps, int(c.method == "fire")], outputs=[
            self.dt, self.alpha, self.positive_steps, self.mix, self.quench, self.steps, self.actuation,
            self.residual, self.done, self.converged, self.diverged])
        damping = c.damping if c.method == "damped" else 0.0
        wp.launch(kernels.integrate, dim=(B, V), device=dev, inputs=[
            self.force, self.moment, m.mass, m.inertia, self.dt, self.alpha, self.mix, self.quench, damping,
            self.done], outputs=[s.disp, s.rot, s.vel, s.omega])

    def _chunk(self):
        if not wp.get_device(self.model.device).is_cuda:
            for _ in range(self.config.check_every):
                self._step()
            return
        if self._graph is None:
            with wp.ScopedCapture(device=self.model.device) as capture:
                for _ in range(self.config.check_every):
                    self._step()
            self._graph = capture.graph
        wp.capture_launch(self._graph)

    def run(self, progress=None) -> RelaxOutcome:
        """Step until every sheet is done. ``progress(steps_done, sheets_done)`` is called after each check."""
        c = self.config
        checks = -(-(c.max_steps + 1) // c.check_every)
        with wp.ScopedDevice(self.model.device):
            for k in range(checks):
                self._chunk()
                done = self.done.numpy()
                if progress is not None:
                    progress((k + 1) * c.check_every, int(done.sum()))
                if done.all():
                    break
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
