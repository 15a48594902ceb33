"""FiberSheet-v0: place fibers one by one on a pneumatic sheet, then inflate it and compare with a target."""

from __future__ import annotations

from functools import lru_cache

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim import FiberPattern, RelaxConfig, SheetSpec, simulate
from sim.fibers import fiber_mask
from sim.grid import disc_mask
from sim.metrics import simulation_error
from sim.spec import as_spec
from sim.targets import TargetError, alignment_for, load_target, validate

from .targets import TargetDistribution

# Reward given when the sheet diverges (non-finite or absurd strain): worse than any plausible error.
DIVERGED_REWARD = -10.0


class FiberSheetEnv(gym.Env):
    """
    ## Description
    An episode designs one fiber pattern for a pneumatic bilayer disc. Each step places one straight
    fiber; there are ``2 k`` steps: the k top-face fibers first, then the k bottom-face fibers. After the
    last fiber the sheet is inflated in the simulator (``sim.simulate``) and its top-face heights are
    compared with the target by the paper's Eq. 1 (``sim.metrics.simulation_error``); a user's target is
    compared after the least-squares offset and tilt between sheet and target are removed (``align``).

    ## Action Space
    ``Box(-1, 1, (4,), float32)`` by default: the fiber's endpoints (x0, y0, x1, y1), each mapped to the
    grid index ``round((a + 1) / 2 * (n - 1))``. With ``action_type="discrete"`` it is
    ``MultiDiscrete([n, n, n, n])``: the grid indices themselves. An action outside its space or with NaN
    raises ``ValueError``; nothing is clipped.

    ## Observation Space
    A ``Dict``:

    | key | shape | dtype | range | meaning |
    |---|---|---|---|---|
    | ``target`` | (n*n,) | float32 | [-10, 10] | target heights / ``height_scale_m``, clipped to +-10; 0 off the disc |
    | ``top`` | (n*n,) | float32 | {0, 1} | voxels of the top face under a fiber placed so far |
    | ``bottom`` | (n*n,) | float32 | {0, 1} | the same for the bottom face |
    | ``remaining`` | () | int64 | 0..2k | fibers still to place (``Discrete(2k + 1)``) |

    The grids are flattened row-major from [i, j] (i along x, j along y), as stable-baselines3's
    ``MultiInputPolicy`` expects flat vectors: ``obs["top"].reshape(n, n)`` gives the mask back.

    ## Rewards
    ``reward="final"`` (default): 0 on every step but the last, then ``-simulation_error`` (a fraction,
    e.g. -0.03 for 3 %). ``reward="delta"``: the sheet is simulated after every fiber and each step earns the
    drop in error (the fiberless sheet's error is the starting point), so the rewards of an episode sum to
    the fiberless error minus the final error. A diverged simulation earns ``DIVERGED_REWARD`` (-10).
    ``info`` always has ``"error"`` (the final error once known, else None; the current one in delta mode),
    ``"design"`` (the fibers so far in the simulator's JSON form) and ``"converged"``.

    ## Starting State
    No fibers; the target is the fixed one given, or a fresh draw from the target distribution.

    ## Episode End
    Termination after the 2k-th fiber. There is no truncation of its own; the registered env's
    ``TimeLimit`` is set one step past the natural end (11 for k = 5), so it never cuts a proper episode.

    ## Arguments
    ``target``: ``"saddle"``, ``"monkey_saddle"``, a path to an (n, n) ``.npy``, an (n, n) array in metres,
    ``"distribution"`` or a ``TargetDistribution`` (a new target at every reset).
    ``fibers_per_face`` (5), ``action_type`` (``"box"`` or ``"discrete"``), ``reward`` (``"final"`` or
    ``"delta"``), ``spec`` (the sheet: a ``SheetSpec``, a dict of its fields or the path of a JSON file of
    them; default the paper's), ``diameter`` (a shortcut for the spec's ``diameter_voxels``, 50 by default),
    ``align`` (``"auto"``: the literal Eq. 1 for ``"saddle"``, ``"monkey_saddle"`` and the distribution, whose
    shapes are the simulator's own; ``"plane"`` for any other target, whose zero and tilt are arbitrary;
    or ``None``/``"plane"`` to choose), ``height_scale_m`` (0.025), ``device`` (``"cpu"``/``"cuda"``),
    ``relax`` (a ``RelaxConfig``), ``render_mode`` (``None`` or ``"rgb_array"``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, target="saddle", fibers_per_face: int = 5, action_type: str = "box", reward: str = "final",
                 diameter: int | None = None, height_scale_m: float = 0.025, device: str = "cpu",
                 relax: RelaxConfig | None = None, render_mode: str | None = None, spec=None, align="auto"):
        if not isinstance(fibers_per_face, int) or fibers_per_face < 1:
            raise ValueError(f"fibers_per_face must be a positive integer, got {fibers_per_face!r}")
        if action_type not in ("box", "discrete"):
            raise ValueError(f"action_type must be 'box' or 'discrete', got {action_type!r}")
        if reward not in ("final", "delta"):
            raise ValueError(f"reward must be 'final' or 'delta', got {reward!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if align not in ("auto", None, "plane"):
            raise ValueError(f"align must be 'auto', None or 'plane', got {align!r}")
        if not height_scale_m > 0:
            raise ValueError(f"height_scale_m must be positive, got {height_scale_m!r}")
        # Not ``self.spec``: gymnasium.Env keeps its registration (EnvSpec) there.
        self.spec_sheet = as_spec(spec, diameter)
        self.relax = relax or RelaxConfig()
        self.k = fibers_per_face
        self.n = n = self.spec_sheet.diameter_voxels
        self.device = device
        self.reward_mode = reward
        self.action_type = action_type
        self.height_scale_m = height_scale_m
        self.render_mode = render_mode
        self._mask = disc_mask(n)

        if isinstance(target, TargetDistribution):
            self.distribution, self.fixed_target = target, None
        elif isinstance(target, str) and target == "distribution":
            self.distribution = TargetDistribution(spec=self.spec_sheet, fibers_per_face=fibers_per_face,
                                                   device=device)
            self.fixed_target = None
        else:
            self.distribution = None
            if isinstance(target, np.ndarray):
                self.fixed_target = validate(target, self.spec_sheet)
            else:
                # Named targets are defined with the default relaxation, whatever ``relax`` the designs use.
                self.fixed_target = load_target(target, self.spec_sheet, RelaxConfig(), device)

        if action_type == "box":
            self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        else:
            self.action_space = spaces.MultiDiscrete([n, n, n, n])
        grid_box = lambda lo, hi: spaces.Box(lo, hi, (n * n,), np.float32)  # noqa: E731
        self.observation_space = spaces.Dict({
            "target": grid_box(-10.0, 10.0), "top": grid_box(0.0, 1.0), "bottom": grid_box(0.0, 1.0),
            "remaining": spaces.Discrete(2 * fibers_per_face + 1),
        })
        if align == "auto":
            align = None if self.distribution is not None else alignment_for(target)
        self.align = align
        self.target = self.fixed_target
        self._scaled_for = None
        self._fibers = {"top": [], "bottom": []}
        self._masks = {"top": np.zeros(n * n, np.float32), "bottom": np.zeros(n * n, np.float32)}
        self._design = {"top": [], "bottom": []}
        self._error = np.nan
        self._shape = None

    # -- episode bookkeeping, shared with the vector env ------------------------------------------------
    def pattern(self) -> FiberPattern:
        return FiberPattern(tuple(self._fibers["top"]), tuple(self._fibers["bottom"]))

    @property
    def placed(self) -> int:
        return len(self._fibers["top"]) + len(self._fibers["bottom"])

    def decode(self, action) -> tuple[int, int, int, int]:
        a = np.asarray(action)
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}")
        return tuple(int(v) for v in self.decode_batch(a[None])[0])

    def decode_batch(self, actions) -> np.ndarray:
        """int64 (B, 4) grid indices from a batch of actions (B, 4); the first bad action raises ValueError."""
        a = np.asarray(actions)
        if self.action_type == "box":
            a = a.astype(np.float64)
            bad = ~np.isfinite(a).all(axis=1)
            if bad.any():
                raise ValueError(f"action {a[bad][0].tolist()} contains NaN or infinity")
            bad = ((a < -1) | (a > 1)).any(axis=1)
            if bad.any():
                raise ValueError(f"action {a[bad][0].tolist()} is outside the action space [-1, 1]^4")
            return np.rint((a + 1) / 2 * (self.n - 1)).astype(np.int64)
        if not np.issubdtype(a.dtype, np.integer):
            f = a.astype(np.float64)
            bad = ~(np.isfinite(f) & (f == np.round(f))).all(axis=1)
            if bad.any():
                raise ValueError(f"action {a[bad][0].tolist()} must be 4 integer grid indices")
        bad = ((a < 0) | (a >= self.n)).any(axis=1)
        if bad.any():
            raise ValueError(f"action {a[bad][0].tolist()} is outside the action space (indices 0..{self.n - 1})")
        return a.astype(np.int64)

    def place(self, action) -> bool:
        """Add the fiber of ``action``; True when the design is complete and must be simulated."""
        return self.add_fiber(self.decode(action))

    def add_fiber(self, fiber: tuple[int, int, int, int]) -> bool:
        """``place`` for a fiber already decoded to grid indices (the vector env decodes a whole batch at once)."""
        if self.target is None:
            raise RuntimeError("call reset() before step()")
        if self.placed >= 2 * self.k:
            raise RuntimeError("the episode is over; call reset()")
        face = "top" if len(self._fibers["top"]) < self.k else "bottom"
        self._fibers[face].append(fiber)
        self._design[face].append(list(fiber))
        # The observation's masks grow with each fiber instead of being rasterized again at every step.
        self._masks[face][_cells(fiber, self.n)] = 1.0
        return self.placed == 2 * self.k or self.reward_mode == "delta"

    def finish(self, heights, diverged: bool, converged: bool):
        """(reward, terminated, info) from the simulated top heights of the current design (or None)."""
        terminated = self.placed == 2 * self.k
        if heights is None:
            return 0.0, terminated, self._info(converged=False)
        if diverged:
            reward, error = DIVERGED_REWARD, np.inf
        else:
            error = float(simulation_error(heights, self.target, align=self.align))
            reward = (self._error - error) if self.reward_mode == "delta" else -error
        self._error = error
        self._shape = None if diverged else heights
        return float(reward), terminated, self._info(converged=converged, diverged=diverged)

    def _info(self, converged: bool, diverged: bool = False) -> dict:
        error = None if np.isnan(self._error) else self._error
        design = {face: list(self._design[face]) for face in ("top", "bottom")}
        return {"error": error, "design": design, "converged": converged, "diverged": diverged}

    def begin(self):
        if self.distribution is not None:
            self.target = self.distribution.sample(self.np_random)[0]
        self._fibers = {"top": [], "bottom": []}
        self._masks = {"top": np.zeros(self.n * self.n, np.float32), "bottom": np.zeros(self.n * self.n, np.float32)}
        self._design = {"top": [], "bottom": []}
        self._shape = None
        self._error = self._flat_error() if self.reward_mode == "delta" else np.nan

    def snapshot(self) -> dict:
        """Everything an episode in progress depends on (target, fibers, error so far, random stream), so a
        training run can be checkpointed and resumed exactly; ``restore`` puts it back."""
        return {"target": self.target, "fibers": {f: list(v) for f, v in self._fibers.items()},
                "error": self._error, "shape": self._shape, "np_random": self.np_random.bit_generator.state}

    def restore(self, snap: dict):
        self.target = snap["target"]
        self._fibers = {f: list(map(tuple, v)) for f, v in snap["fibers"].items()}
        self._masks = {f: self.pattern().mask(f, self.n).ravel().astype(np.float32) for f in ("top", "bottom")}
        self._design = {f: [list(fiber) for fiber in v] for f, v in self._fibers.items()}
        self._error, self._shape = snap["error"], snap["shape"]
        self.np_random.bit_generator.state = snap["np_random"]

    def _flat_error(self) -> float:
        flat = _flat_top(self.spec_sheet, self.relax, self.device)
        return float(simulation_error(flat, self.target, align=self.align))

    def _scaled_target(self) -> np.ndarray:
        """float32 (n*n,): the target as the observation shows it, worked out once per target."""
        if self._scaled_for is not self.target:
            scaled = np.clip(np.nan_to_num(self.target / self.height_scale_m), -10, 10)
            self._scaled, self._scaled_for = scaled.astype(np.float32).ravel(), self.target
        return self._scaled

    def observation(self, copy: bool = True) -> dict:
        """The observation (see the table above); copy=False gives the env's own arrays, for a caller that only
        copies them on (the vector env)."""
        take = np.copy if copy else (lambda a: a)  # noqa: E731
        return {
            "target": take(self._scaled_target()),
            "top": take(self._masks["top"]),
            "bottom": take(self._masks["bottom"]),
            "remaining": np.int64(2 * self.k - self.placed),
        }

    # -- Gymnasium API --------------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.begin()
        return self.observation(), self._info(converged=False)

    def step(self, action):
        if self.place(action):
            result = simulate(self.pattern(), spec=self.spec_sheet, config=self.relax, device=self.device)
            reward, terminated, info = self.finish(result.top[0], bool(result.diverged[0]),
                                                   bool(result.converged[0]))
        else:
            reward, terminated, info = self.finish(None, False, False)
        return self.observation(), reward, terminated, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_rgb

        return render_rgb(self.target, self.pattern(), self._shape, self._error)


@lru_cache(maxsize=65536)
def _cells(fiber: tuple[int, int, int, int], n: int) -> np.ndarray:
    """The flat indices of a fiber's voxels in the observation's grids (a training run places millions)."""
    return np.flatnonzero(fiber_mask(fiber, n))


_FLAT = {}


def _flat_top(spec: SheetSpec, relax: RelaxConfig, device: str) -> np.ndarray:
    """The fiberless sheet's top heights, simulated once per process (the start of delta rewards)."""
    key = (spec, relax, device)
    if key not in _FLAT:
        _FLAT[key] = simulate(FiberPattern(), spec=spec, config=relax, device=device).top[0]
    return _FLAT[key]


__all__ = ["DIVERGED_REWARD", "FiberSheetEnv", "TargetError"]
