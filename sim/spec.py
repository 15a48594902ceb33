"""Sheet and relaxation settings: every physical number in one keyword-only dataclass, units in the names."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path


def _is_number(value) -> bool:
    # JSON's true/false would pass for 1 and 0 as Python ints; a setting written as a string is a mistake too.
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# What a sheet's numbers may be, SI units: from a 10 um voxel to a 1 m one, and moduli from a gel to steel and beyond.
PLAUSIBLE = {"voxel_size_m": (1e-5, 1.0), "passive_modulus_pa": (1.0, 1e12), "active_modulus_pa": (1.0, 1e12),
             "fiber_modulus_pa": (1.0, 1e12)}


@dataclass(frozen=True, kw_only=True)
class SheetSpec:
    """The inflatable bilayer: a disc of voxels in three layers (paper §II.B, Voxelyze reference settings).

    Voxel (i, j) is in the disc iff (i - c)^2 + (j - c)^2 < (n/2)^2 with c = (n - 1)/2.
    Layer 0 is the bottom face, 1 the expanding middle layer, 2 the top face.
    Poisson's ratio is 0 (as in the paper), so no volume coupling is modelled. With no gravity and no
    contact the static equilibrium does not depend on the density: the relaxation uses stiffness-scaled
    masses instead, and ``density_kg_m3`` is kept only as a description of the material.
    """

    diameter_voxels: int = 50
    voxel_size_m: float = 0.0028
    passive_modulus_pa: float = 68_900.0
    active_modulus_pa: float = 160_000.0
    fiber_modulus_pa: float = 9_000_000.0
    density_kg_m3: float = 1000.0
    # Fractional growth of the middle voxels' nominal size, in all three directions, when fully inflated.
    active_growth: float = 0.30

    def __post_init__(self):
        if not isinstance(self.diameter_voxels, int) or isinstance(self.diameter_voxels, bool):
            raise ValueError(f"diameter_voxels must be an integer, got {self.diameter_voxels!r}")
        if self.diameter_voxels < 3:
            raise ValueError(f"diameter_voxels must be at least 3, got {self.diameter_voxels}")
        for name in ("voxel_size_m", "passive_modulus_pa", "active_modulus_pa", "fiber_modulus_pa", "density_kg_m3"):
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
            low, high = PLAUSIBLE.get(name, (0.0, math.inf))
            if not low <= value <= high:
                # Far outside, the beams' stiffnesses over- or underflow and no sheet settles.
                raise ValueError(f"{name} must lie in [{low:g}, {high:g}] (SI units), got {value!r}")
        growth = self.active_growth
        if not (_is_number(growth) and math.isfinite(growth) and -0.5 < growth < 2.0):
            raise ValueError(f"active_growth must be a finite fraction in (-0.5, 2), got {self.active_growth!r}")

    @property
    def grid_shape(self) -> tuple[int, int]:
        return (self.diameter_voxels, self.diameter_voxels)

    def same_grid(self, other: SheetSpec) -> bool:
        return self.diameter_voxels == other.diameter_voxels and self.voxel_size_m == other.voxel_size_m

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data) -> SheetSpec:
        """The inverse of ``to_dict``; keys left out keep their defaults, an unknown key is an error."""
        if not isinstance(data, dict):
            raise ValueError(f"a sheet spec is an object of settings such as {{\"voxel_size_m\": 0.0028}}, "
                             f"got {type(data).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = [key for key in data if key not in known]
        if unknown:
            raise ValueError(f"unknown sheet setting(s) {', '.join(map(repr, unknown))}; "
                             f"the settings are {', '.join(known)}")
        return cls(**data)


def load_spec(path, defaults: dict | None = None) -> SheetSpec:
    """A SheetSpec from a JSON file (an object of SheetSpec's fields); ``defaults`` fill the keys it leaves out.

    Every problem (no such file, not JSON, an unknown key, a bad value) is a ValueError naming the file.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such sheet spec file") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the sheet spec ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file; a sheet spec is JSON") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    try:
        if isinstance(data, dict) and defaults:
            data = {**defaults, **data}
        return SheetSpec.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def as_spec(spec=None, diameter: int | None = None) -> SheetSpec:
    """A SheetSpec from None (the default sheet), a SheetSpec, a dict of its fields, or the path of a JSON file.

    ``diameter`` is a shortcut for ``diameter_voxels``: it fills in where a dict or file leaves that out, and
    must agree with a spec that sets it.
    """
    fill = {} if diameter is None else {"diameter_voxels": diameter}
    if spec is None:
        sheet = SheetSpec(**fill)
    elif isinstance(spec, SheetSpec):
        sheet = spec
    elif isinstance(spec, dict):
        sheet = SheetSpec.from_dict({**fill, **spec})
    elif isinstance(spec, (str, Path)):
        sheet = load_spec(spec, defaults=fill)
    else:
        raise ValueError(f"spec must be a SheetSpec, a dict of its settings or a JSON file's path, "
                         f"got {type(spec).__name__}")
    if diameter is not None and sheet.diameter_voxels != diameter:
        raise ValueError(f"diameter {diameter} disagrees with the spec's diameter_voxels {sheet.diameter_voxels}; "
                         "give only one of them")
    return sheet


def batch_specs(spec, count: int) -> list[SheetSpec]:
    """One SheetSpec per sheet from None (the default), one spec, or a list; all on the same grid."""
    if spec is None:
        spec = SheetSpec()
    specs = [spec] * count if isinstance(spec, SheetSpec) else list(spec)
    if len(specs) != count:
        raise ValueError(f"got {len(specs)} sheet specs for {count} designs")
    for k, s in enumerate(specs):
        if not s.same_grid(specs[0]):
            raise ValueError(f"sheet {k}: every sheet of a batch needs the same diameter_voxels and voxel_size_m")
    return specs


@dataclass(frozen=True, kw_only=True)
class RelaxConfig:
    """How the static equilibrium is found.

    The default relaxation is FIRE (Bitzek et al. 2006) on stiffness-scaled masses: every voxel gets the
    mass and inertia that give it the same critical time step, which is a diagonal preconditioner and
    leaves the equilibrium unchanged. Time is therefore in scaled units (the Gershgorin bound puts the stability
    limit at dt = 2).

    A sheet is settled when, after the inflation ramp, its residual has stayed under ``tolerance`` for
    ``settle_steps`` steps in a row. The residual is the largest step a voxel would take to balance its
    force or moment alone (|F|/k for translation, |M|/k_rot for rotation), relative to the voxel size: a
    dimensionless displacement. With ``motion_weight`` 1 it also holds each voxel's motion per unit time
    (|v|/L, |w|), so a sheet still coasting along a soft bending mode, where the forces are tiny but the
    shape is still changing, is not called settled; the few steps in a row keep the moment just after a
    FIRE restart, when every velocity is zero, from passing for rest. With the force test alone, 22 % of
    random 50-voxel designs stopped more than 5 % (Σ|Δh|/Σ|h|) from their equilibrium, the worst 46 %;
    with both, 0.8 % and 6 %, for 39 % more steps (bench/NOTES.md).
    """

    # "fire" (default) or "damped": plain explicit stepping with viscous damping, the Voxelyze-style baseline.
    method: str = "fire"
    max_steps: int = 30_000
    # Inflation follows a half-cosine from 0 to full growth over this many steps, then is held.
    ramp_steps: int = 500
    tolerance: float = 1e-6
    motion_weight: float = 1.0
    settle_steps: int = 10
    # The host looks at the per-sheet flags every this many steps (one device sync).
    check_every: int = 250
    dt_start: float = 0.25
    # 0.7 of the stability limit: on random designs 1.4 settled in 8-19 % fewer steps than 1.0, and closer to
    # the tight-tolerance equilibrium; 1.8 set off slow oscillations (bench/NOTES.md).
    dt_max: float = 1.4
    dt_min: float = 0.02
    fire_alpha_start: float = 0.1
    fire_alpha_decay: float = 0.99
    fire_dt_grow: float = 1.1
    fire_dt_shrink: float = 0.5
    fire_delay_steps: int = 5
    # On a FIRE restart, step back this fraction of the last step before zeroing the velocities (FIRE 2.0: 0.5).
    fire_backtrack: float = 0.0
    # Fraction of the velocity removed each step by the "damped" method.
    damping: float = 0.02
    # A bond strained beyond this (as a fraction of its rest length) marks its sheet as diverged.
    divergence_strain: float = 5.0

    def __post_init__(self):
        if self.method not in ("fire", "damped"):
            raise ValueError(f"method must be 'fire' or 'damped', got {self.method!r}")
        if not 0.0 <= self.damping < 1.0:
            raise ValueError(f"damping must be in [0, 1), got {self.damping!r}")
        positive_ints = ("max_steps", "ramp_steps", "check_every", "settle_steps")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.ramp_steps >= self.max_steps:
            raise ValueError(f"ramp_steps ({self.ramp_steps}) must be below max_steps ({self.max_steps})")
        if not (math.isfinite(self.motion_weight) and self.motion_weight >= 0.0):
            raise ValueError(f"motion_weight must be a finite number >= 0, got {self.motion_weight!r}")
        if not 0.0 <= self.fire_backtrack <= 1.0:
            raise ValueError(f"fire_backtrack must be in [0, 1], got {self.fire_backtrack!r}")
        for name in ("tolerance", "dt_start", "dt_max", "dt_min", "divergence_strain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if not self.dt_min <= self.dt_start <= self.dt_max:
            raise ValueError("need dt_min <= dt_start <= dt_max")

    def to_dict(self) -> dict:
        return asdict(self)
