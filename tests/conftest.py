import os
from pathlib import Path

import pytest

# Headless rendering through EGL (Mesa's software EGL on CPU machines).
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
# Single-threaded llvmpipe before any test creates a GL context, so forked DataLoader workers can render.
os.environ.setdefault("LP_NUM_THREADS", "0")
os.environ.setdefault("WANDB_MODE", "disabled")

REPO = Path(__file__).resolve().parents[1]


def _lmo_sample_dir() -> Path:
    env = os.environ.get("RNNPOSE_LMO_SAMPLE")
    return Path(env) if env else REPO.parent / "shared" / "data" / "lmo_sample"


@pytest.fixture(scope="session")
def lmo_sample() -> Path:
    """The real Occlusion-LINEMOD sample in BOP format; tests using it skip where it is absent."""
    path = _lmo_sample_dir()
    if not (path / "models" / "models_info.json").is_file():
        pytest.skip(f"LM-O sample not found at {path} (set RNNPOSE_LMO_SAMPLE to its folder)")
    return path
