"""The built-in default sequence: a synthetic EuRoC-like run rendered once and then reused.

It lives in a cache folder (``$AVIO_CACHE`` or ``~/.cache/avio``), is rendered into a temporary
folder and moved into place only when complete, so an interrupted render is never reused.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

DEFAULT_PRESET = "euroc_like"
DEFAULT_SECONDS = 20.0
DEFAULT_SEED = 0


def cache_dir() -> Path:
    """Where avio keeps generated data (``$AVIO_CACHE`` or ``~/.cache/avio``)."""
    return Path(os.environ.get("AVIO_CACHE", Path.home() / ".cache" / "avio"))


def default_sequence_path(
    preset: str = DEFAULT_PRESET, seconds: float = DEFAULT_SECONDS, seed: int = DEFAULT_SEED
) -> Path:
    """Folder of the default synthetic sequence for these parameters."""
    return cache_dir() / "sequences" / f"{preset}_{seconds:g}s_seed{seed}"


def ensure_default_sequence(
    preset: str = DEFAULT_PRESET,
    seconds: float = DEFAULT_SECONDS,
    seed: int = DEFAULT_SEED,
    progress: bool = True,
) -> tuple[Path, dict | None]:
    """Render the default sequence unless a complete copy exists; returns (path, summary|None)."""
    # Imported here for start-up time: the renderer (scipy, scikit-image, ~1.5 s) loads only
    # when the sequence is rendered; the scripts read this module's defaults at parse time.
    from avio.data.synthetic import generate_sequence

    path = default_sequence_path(preset, seconds, seed)
    if (path / "mav0" / "synthetic.yaml").is_file():
        return path, None
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        summary = generate_sequence(tmp, preset=preset, seconds=seconds, seed=seed,
                                    progress=progress)
        shutil.rmtree(path, ignore_errors=True)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path, summary
