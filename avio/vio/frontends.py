"""The front end a run names: ``make_frontend`` (learned, KLT, or the synthetic oracle).

Its own module so that the offline runner (``avio.vio.run``) and the streaming API
(``avio.vio.stream``) both build front ends without importing each other.
"""

from __future__ import annotations

from pathlib import Path

from avio.data.sequence import Sequence
from avio.errors import ConfigError
from avio.frontend.edges import Frontend

FRONTENDS = ("learned", "klt")


def make_frontend(name: str, weights: str | Path | None = None, iterations: int = 1,
                  seq: Sequence | None = None,
                  input_size: tuple[int, int] | None = None, encoder_runtime: str | None = None,
                  edge_reuse_px: float | None = None, precision: str = "auto",
                  device: str = "cpu") -> Frontend:
    """The front end called ``name``: ``learned`` (shipped or given weights, at most
    ``input_size`` pixels seen by the network, its encoder run by ``encoder_runtime`` (None:
    ONNX Runtime on the CPU, the torch module elsewhere), its torch work on ``device``, an
    edge's correlation reused while its start moves at most ``edge_reuse_px``, None: the
    default, 0: read afresh every call), ``klt``, or ``oracle`` (exact matches from the ground
    truth of ``seq``, synthetic data only). ``precision``: the learned front end's per-edge
    networks in bfloat16 or float32 (``auto``: bfloat16 where the CPU has it natively;
    avio.frontend.precision). KLT runs on the CPU whatever ``device`` says (OpenCV).

    Each front end is imported when chosen: only the chosen one's dependencies load (ONNX
    Runtime, OpenCV)."""
    if name == "learned":
        from avio.frontend.learned import DEFAULT_EDGE_REUSE_PX, LearnedFrontend

        reuse = DEFAULT_EDGE_REUSE_PX if edge_reuse_px is None else edge_reuse_px
        return LearnedFrontend(weights=weights, iterations=iterations, max_input_size=input_size,
                               encoder_runtime=encoder_runtime, edge_reuse_px=reuse,
                               precision=precision, device=device)
    if (weights is not None or iterations != 1 or input_size is not None
            or edge_reuse_px is not None or precision not in ("auto", "fp32")):
        raise ConfigError("--weights, --iterations, --input-size, --edge-reuse-px and "
                          "--precision bf16 apply to the learned front end only")
    if name == "klt":
        from avio.frontend.klt import KltFrontend

        return KltFrontend()
    if name == "oracle" and seq is not None:
        from avio.frontend.oracle import OracleFrontend

        return OracleFrontend(seq)
    raise ConfigError(f"unknown front end {name!r}; choose from {FRONTENDS}")
