"""The front end's frozen image encoder run by ONNX Runtime, a CPU inference engine.

On this project's 2-core CPU the encoder (376x240 input) takes ~30 ms a frame under ONNX
Runtime against ~65 ms under torch, with the same numbers to ~2e-6. The torch module stays the
one that is trained and loaded; this wraps an in-memory export of it (0.4 s, at construction),
with the image height and width left free. Online learning adapts only the correspondence
predictor, so the export stays valid while the system learns.
"""

from __future__ import annotations

import io
import warnings

import numpy as np
import onnxruntime as ort
import torch
from torch import nn

from avio.learning.frontend_net import FrameFeatures, FrontendNet


class _EncodeOutputs(nn.Module):
    """``FrontendNet.encode`` with its outputs as a flat tuple (what an ONNX graph returns)."""

    def __init__(self, net: FrontendNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, images_u8: torch.Tensor) -> tuple[torch.Tensor, ...]:
        f = self.net.encode(images_u8)
        return (*f.pyramid, f.context)


class OnnxEncoder:
    """Grey uint8 images (1,H,W) -> :class:`FrameFeatures`, as ``net.encode`` computes them."""

    def __init__(self, net: FrontendNet, threads: int | None = None) -> None:
        module = _EncodeOutputs(net).eval()
        example = torch.zeros((1, 8 * 8, 8 * 8), dtype=torch.uint8)
        buf = io.BytesIO()
        with warnings.catch_warnings(), torch.no_grad():
            # the exporter warns about the encoder's size check, a Python branch it traces once
            warnings.simplefilter("ignore")
            torch.onnx.export(module, (example,), buf, opset_version=17, dynamo=False,
                              input_names=["image"],
                              dynamic_axes={"image": {1: "height", 2: "width"}})
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads or torch.get_num_threads())
        opts.inter_op_num_threads = 1
        # idle pool threads would spin and take the cores torch needs between two frames
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(buf.getvalue(), opts,
                                            providers=["CPUExecutionProvider"])
        self.levels = net.config.corr_levels

    def __call__(self, images_u8: torch.Tensor) -> FrameFeatures:
        out = self.session.run(None, {"image": np.ascontiguousarray(images_u8.numpy())})
        tensors = [torch.from_numpy(o) for o in out]
        return FrameFeatures(tensors[:self.levels], tensors[self.levels])
