"""The learned front end's per-edge networks in bfloat16: CPU detection, the copy that follows
online learning, and predictions that agree with float32."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from avio.errors import ConfigError
from avio.frontend.edges import PatchSet
from avio.frontend.learned import LOW_PRECISION_BUCKET, LearnedFrontend
from avio.frontend.precision import LowPrecisionCopy, cpu_has_native_bf16, resolve_precision
from avio.learning.correspondence import bf16_correlation_available

_FLAGS = "processor\t: 0\nflags\t\t: fpu sse2 avx2 {}\nbugs\t\t: none\n"


@pytest.mark.parametrize(("extra", "native"), [
    ("avx512f avx512_bf16", True), ("amx_tile amx_bf16", True), ("avx512f avx512_vnni", False),
    ("", False)])
def test_native_bf16_is_read_from_the_cpu_flags(extra: str, native: bool) -> None:
    assert cpu_has_native_bf16(_FLAGS.format(extra)) is native
    assert cpu_has_native_bf16("processor\t: 0\n") is False  # no flags line: not assumed


def test_precision_choice() -> None:
    assert resolve_precision("fp32") == "fp32" and resolve_precision("bf16") == "bf16"
    assert resolve_precision("auto") == ("bf16" if cpu_has_native_bf16() else "fp32")
    with pytest.raises(ConfigError, match="precision 'fp16'"):
        resolve_precision("fp16")
    with pytest.raises(ConfigError, match="precision"):
        LearnedFrontend(precision="half")


def test_low_precision_copy_follows_in_place_updates_and_replacements() -> None:
    """An optimiser step writes the parameters in place: the next ``get`` copies them again;
    without a change the same copy is returned; a replaced module is copied too."""
    torch.manual_seed(0)
    holder = {"m": nn.Linear(4, 3)}
    low = LowPrecisionCopy(lambda: holder["m"])
    first = low.get()
    assert first.weight.dtype == torch.bfloat16 and not first.weight.requires_grad
    assert low.get() is first
    opt = torch.optim.SGD(holder["m"].parameters(), lr=0.5)
    holder["m"](torch.ones(2, 4)).sum().backward()
    opt.step()
    second = low.get()
    assert second is not first
    torch.testing.assert_close(second.weight.float(), holder["m"].weight.detach(),
                               atol=1e-2, rtol=1e-2)
    holder["m"] = nn.Linear(4, 3)
    third = low.get()
    assert third is not second
    torch.testing.assert_close(third.bias.float(), holder["m"].bias.detach(), atol=1e-2,
                               rtol=1e-2)


def _window(fe: LearnedFrontend, n_frames: int, n_p: int, seed: int
            ) -> tuple[PatchSet, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random frames in ``fe`` and every edge of ``n_p`` patches into every other frame."""
    rng = np.random.default_rng(seed)
    for k in range(n_frames):
        fe.add_frame(k, (rng.random((240, 376)) * 255).astype(np.uint8))
    gen = torch.Generator().manual_seed(seed)
    pf = torch.arange(n_frames).repeat_interleave(n_p // n_frames)
    uv = (torch.rand(len(pf), 2, generator=gen) * torch.tensor([320.0, 190.0]) + 25).double()
    patches = PatchSet(pf, uv, torch.ones(len(pf), dtype=torch.float64))
    ep = torch.arange(len(pf)).repeat_interleave(n_frames)
    ed = torch.arange(n_frames).repeat(len(pf))
    keep = pf[ep] != ed
    ep, ed = ep[keep], ed[keep]
    init = uv[ep] + torch.randn(len(ep), 2, generator=gen, dtype=torch.float64)
    return patches, ep, ed, init


@pytest.mark.parametrize("reuse_px", [2.0, 0.0])
def test_bf16_predictions_agree_with_fp32(reuse_px: float) -> None:
    """The same window predicted in float32 and in bfloat16 (edge counts not a multiple of the
    padding bucket, so the padding edges are exercised): the flow differs by under 2 % of its
    size (measured 1.0 %; random images give deltas of ~4 px, real ones under 1 px),
    confidences by under 0.02 (measured 0.005), with and without the edge cache."""
    full = LearnedFrontend(edge_reuse_px=reuse_px, precision="fp32")
    low = LearnedFrontend(edge_reuse_px=reuse_px, precision="bf16")
    assert low.precision == "bf16" and full.precision == "fp32"
    for fe in (full, low):
        patches, ep, ed, init = _window(fe, 6, 96, seed=4)
    assert len(ep) % LOW_PRECISION_BUCKET != 0
    for moved in (0.0, 0.7):  # the second call reuses the first's edges (reuse_px 2)
        a = full.predict(patches, ep, ed, init + moved)
        b = low.predict(patches, ep, ed, init + moved)
        assert b.target_uv.dtype == a.target_uv.dtype
        flow = a.target_uv - (init + moved)
        assert flow.abs().median() > 0.5  # the network moved the targets: not a trivial match
        assert float((b.target_uv - a.target_uv).norm() / flow.norm()) < 0.02
        torch.testing.assert_close(b.confidence, a.confidence, atol=0.02, rtol=0)


def test_padding_edges_do_not_change_the_real_ones() -> None:
    """The bucket padding adds edges of their own patch and frame pair: the real edges' outputs
    equal an unpadded bfloat16 call's (to bfloat16 rounding of the kernels)."""
    fe = LearnedFrontend(precision="bf16")
    torch.manual_seed(2)
    n = 5 * 58  # 290 edges: one bucket and 34 more; every (patch, target) once, as in a window
    x = torch.randn(n, fe.net.update.norm.normalized_shape[0])
    ep = torch.arange(n) // 5
    pf = torch.arange(int(ep.max()) + 1) % 5
    dst = torch.arange(n) % 5
    rank = torch.arange(5)
    assert n % LOW_PRECISION_BUCKET != 0
    delta, conf = fe._refine(x, pf, ep, dst, rank)
    assert delta.shape == (n, 2) and delta.dtype == torch.float32
    with torch.no_grad():
        src, d = fe.net.edge_frames(pf, ep, dst, rank)
        ref_delta, ref_conf = fe._low.get().refine(x.bfloat16(), ep, src, d)
    torch.testing.assert_close(delta, ref_delta.float(), atol=2e-2, rtol=2e-2)
    torch.testing.assert_close(conf, ref_conf.float(), atol=1e-2, rtol=0)


@pytest.mark.skipif(not bf16_correlation_available(),
                    reason="the CPU has no AVX-512 BF16 (the float32 correlation runs)")
def test_bf16_front_end_reads_its_correlation_in_bf16() -> None:
    """On a CPU with AVX-512 BF16 the bfloat16 front end reads its correlation in bfloat16; the
    predictions differ from those with the float32 correlation (rounded to bfloat16 after) by
    the rounding of the 64 input channels only: flow under 1 % of its size (measured 0.56 %),
    confidences under 0.01 apart (measured 0.004). The float32 front end keeps the float32
    kernel."""
    assert not LearnedFrontend(precision="fp32")._bf16_corr
    fast = LearnedFrontend(precision="bf16")
    ref = LearnedFrontend(precision="bf16")
    assert fast._bf16_corr and fast.store.pair_words
    ref._bf16_corr = False  # the float32 kernel, as before the bfloat16 correlation
    for fe in (fast, ref):
        patches, ep, ed, init = _window(fe, 6, 96, seed=5)
    assert len(fast.store.words) == fast.net.config.corr_levels
    a, b = ref.predict(patches, ep, ed, init), fast.predict(patches, ep, ed, init)
    flow = a.target_uv - init
    assert flow.abs().median() > 0.5
    assert float((b.target_uv - a.target_uv).norm() / flow.norm()) < 0.01
    torch.testing.assert_close(b.confidence, a.confidence, atol=0.01, rtol=0)
