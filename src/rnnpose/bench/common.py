"""Timing, tables and JSON lines shared by the benchmarks."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable, Sequence

import torch


def synchronize(device: torch.device | str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def time_call(fn: Callable[[], object], device: torch.device | str, repeats: int = 5, warmup: int = 1) -> float:
    """Median seconds of `fn()` over `repeats` calls after `warmup` calls, synchronised on CUDA."""
    for _ in range(warmup):
        fn()
    synchronize(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def emit(bench: str, record: dict) -> None:
    """One machine-readable line: `BENCH {"bench": ..., ...}`."""
    print("BENCH " + json.dumps({"bench": bench, **record}), flush=True)


def print_table(title: str, columns: Sequence[str], rows: Sequence[Sequence]) -> None:
    """A plain-text table with a title line."""
    cells = [[_cell(v) for v in row] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(columns)]
    print(f"\n{title}")
    print(" | ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(columns, widths))))
    print("-+-".join("-" * w for w in widths))
    for row in cells:
        print(" | ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(zip(row, widths))))
    print(flush=True)


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.2f}" if abs(value) >= 0.01 or value == 0 else f"{value:.4f}"
    return str(value)


def device_name(device: torch.device | str) -> str:
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    import platform

    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def build_loop(config: str, overrides: Sequence[str] = ()):
    """The refinement loop of `conf/model/<config>.yaml` (with Hydra overrides, e.g. `model.crop_size=96`)."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate

    import rnnpose.conf  # noqa: F401  (resolvers)

    GlobalHydra.instance().clear()
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        cfg = compose(config_name=None, overrides=[f"+model={config}", *overrides])
    return instantiate(cfg.model)


def synthetic_batch(batch_size: int, patch_size: int, device: torch.device | str, num_points: int = 2048,
                    object_name: str | None = None):
    """(batch of fixed synthetic samples of the built-in objects, or of one of them, on `device`, their
    registry, a renderer)."""
    from rnnpose.data_modules.synthetic import SampleSettings, SyntheticPoseDataset
    from rnnpose.objects import builtin_objects
    from rnnpose.render.pyrender_backend import PyrenderRenderer

    objects = builtin_objects(num_points=num_points, names=None if object_name is None else [object_name])
    renderer = PyrenderRenderer()
    dataset = SyntheticPoseDataset(objects, renderer, length=batch_size, split="val",
                                   settings=SampleSettings(patch_size=patch_size))
    batch = torch.utils.data.default_collate([dataset[i] for i in range(batch_size)])
    return {k: v.to(device) for k, v in batch.items()}, objects, renderer
