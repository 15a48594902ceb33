"""FiberSheet-v0: a Gymnasium environment that places fibers one by one on a pneumatic sheet.

``import envs`` registers it; then ``gymnasium.make("FiberSheet-v0")`` and
``gymnasium.make_vec("FiberSheet-v0", num_envs=N)`` (the native batched vector env) work, as does
``gymnasium.make("envs:FiberSheet-v0")`` without the import. With ``fibers_per_face=K`` other than 5,
pass ``max_episode_steps=2 * K + 1`` to ``make``.
"""

import gymnasium

from .fiber_sheet import FiberSheetEnv
from .held_out import HeldOutTarget, held_out_set
from .targets import TargetDistribution
from .vector import FiberSheetVectorEnv

if "FiberSheet-v0" not in gymnasium.registry:
    gymnasium.register(
        id="FiberSheet-v0",
        entry_point="envs.fiber_sheet:FiberSheetEnv",
        vector_entry_point="envs.vector:FiberSheetVectorEnv",
        max_episode_steps=11,  # one past the 2k = 10 fibers: a safety cap, never the end
    )

__all__ = ["FiberSheetEnv", "FiberSheetVectorEnv", "HeldOutTarget", "TargetDistribution", "held_out_set"]
