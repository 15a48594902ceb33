"""Which devices a batch runs on, and how it is split into shards."""

from __future__ import annotations

import ctypes
import os
import sys
import tempfile

import numpy as np
import warp as wp

# What Warp's native library prints at start-up on a machine without the NVIDIA driver.
NO_DRIVER = "Could not find or load the NVIDIA CUDA driver"


def cuda_driver_loadable() -> bool:
    """Whether the NVIDIA driver library opens here: where it does not, Warp has no GPU to offer."""
    for name in ("libcuda.so.1", "libcuda.so", "nvcuda.dll", "libcuda.dylib"):
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def init_warp():
    """``wp.init()``, without Warp's warning about the missing CUDA driver where there is no driver.

    On a CPU-only machine that line would open every command's output though nobody asked for a GPU; a
    request for a CUDA device still fails, with a message of ours (``resolve_devices``). The warning is
    printed by Warp's C library, so it is caught at the file descriptor; anything else printed is passed on.
    """
    if cuda_driver_loadable():
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as caught:
        os.dup2(caught.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        text = caught.read().decode(errors="replace")
    # The warning may lack its own newline, so drop it by its text rather than by line.
    rest = text.replace(f"Warp CUDA warning: {NO_DRIVER}. GPU execution will not be available.", "")
    if rest.strip():
        sys.stderr.write(rest)


def _why_no_cuda() -> str:
    return "" if cuda_driver_loadable() else " (Warp could not find or load the NVIDIA CUDA driver)"


def resolve_devices(device) -> list[str]:
    """Device names from "cpu", "cuda", "cuda:1", "cuda:0,cuda:1", "cuda:all" (every visible GPU) or a list."""
    if isinstance(device, str):
        if device == "cuda:all":
            names = [d.alias for d in wp.get_cuda_devices()]
            if not names:
                raise ValueError(f"device 'cuda:all': no CUDA device is visible here{_why_no_cuda()}")
        else:
            names = [part.strip() for part in device.split(",") if part.strip()]
    else:
        names = [str(d) for d in device]
    if not names:
        raise ValueError(f"no device named in {device!r}")
    for name in names:
        if name.startswith("cuda") and not wp.is_cuda_available():
            raise ValueError(f"device {name!r}: no CUDA device is available here{_why_no_cuda()}; use 'cpu'")
        try:
            wp.get_device(name)
        except Exception as err:  # Warp raises a bare RuntimeError for unknown names
            raise ValueError(f"unknown device {name!r} ({err})") from None
    return names


def usable_cores() -> int:
    """The cores this process may use: its CPU affinity, capped by OMP_NUM_THREADS where that is set (as Ray
    sets it to a task's share of cores, and as a user sets it to leave cores to others)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    first = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    return max(1, min(cores, int(first))) if first.isdigit() and int(first) > 0 else cores


def plan_shards(batch: int, devices: list[str], shards: int | None = None) -> list[tuple[str, np.ndarray]]:
    """Contiguous, balanced slices of range(batch), dealt round-robin over the devices.

    By default a GPU takes one shard, and the CPU one per core: Warp's CPU kernels run on one thread, and
    a thread per shard keeps every core busy.
    """
    cuda = [wp.get_device(d).is_cuda for d in devices]
    if any(cuda) and not all(cuda):  # the CPU is so much slower that mixing would only wait for it
        raise ValueError(f"devices {devices}: use either the CPU or GPUs, not both in one batch")
    if shards is None:
        shards = len(devices) if all(cuda) else len(devices) * usable_cores()
    if not isinstance(shards, (int, np.integer)) or shards < 1:
        raise ValueError(f"shards must be a positive integer, got {shards!r}")
    parts = np.array_split(np.arange(batch), max(1, min(int(shards), batch)))
    return [(devices[k % len(devices)], idx) for k, idx in enumerate(parts)]
