"""Distillation of the correspondence predictor: the recorder is transparent, the student
keeps the teacher's encoders, training lowers the distillation loss and resumes exactly."""

from __future__ import annotations

import pytest
import torch

from avio.errors import ConfigError
from avio.learning.distill import (
    CallRecorder,
    DistillConfig,
    distill_terms,
    evaluate,
    make_student,
    train_student,
)
from avio.learning.frontend_net import FrontendConfig, FrontendNet

CFG = FrontendConfig("tiny", 64, 48, 8, 16, 24, 32, 4, 100)


def _call_inputs(seed: int) -> tuple:
    """A 3-frame, 6-patch graph of every patch to every other frame on random images."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(0)
    net = FrontendNet(CFG).eval()
    with torch.no_grad():
        net.update.delta[1].weight.normal_(0, 0.3)  # a teacher with non-zero corrections
        feats = net.encode(torch.randint(0, 255, (3, 48, 64), dtype=torch.uint8, generator=g))
        frame = torch.tensor([0, 0, 1, 1, 2, 2])
        centers = torch.rand(6, 2, generator=g) * torch.tensor([12.0, 8.0]) + 2.0
        gmap, ctx = net.patch_features(feats, frame, centers)
    ep = torch.tensor([p for p in range(6) for f in range(3) if f != int(frame[p])])
    ed = torch.tensor([f for p in range(6) for f in range(3) if f != int(frame[p])])
    coords = centers[ep] + torch.randn(len(ep), 2, generator=g)
    return net, (feats, gmap, ctx, frame, ep, ed, coords)


def test_recorder_returns_the_teachers_outputs_and_keeps_every_nth_call() -> None:
    net, args = _call_inputs(0)
    with torch.no_grad():
        want = net.predict(*args)
        rec = CallRecorder(net, every=2, min_edges=1, jitter_px=1.0)
        outs = [rec(*args) for _ in range(3)]
    for delta, conf in outs:
        assert torch.equal(delta, want[0]) and torch.equal(conf, want[1])
    assert rec.seen == 3
    assert len(rec.calls) == 4  # calls 0 and 2, each as is and jittered
    plain, jittered = rec.calls[0], rec.calls[1]
    assert torch.allclose(plain.delta, want[0]) and torch.allclose(plain.conf, want[1])
    assert not torch.allclose(jittered.delta, plain.delta)  # other starts, other corrections
    assert plain.corr.dtype == torch.float16 and plain.edges == len(args[4])
    with pytest.raises(ConfigError):
        CallRecorder(net, every=0)


def test_recorder_driven_by_a_student_returns_its_outputs_and_keeps_the_teachers() -> None:
    net, args = _call_inputs(0)
    student = make_student(net, 16).eval()
    with torch.no_grad():
        teacher_out, student_out = net.predict(*args), student.predict(*args)
        rec = CallRecorder(net, every=1, min_edges=1, jitter_px=0.0, student=student)
        got = rec(*args)
    assert torch.allclose(got[0], student_out[0]) and torch.allclose(got[1], student_out[1])
    assert torch.allclose(rec.calls[0].delta, teacher_out[0])
    assert torch.allclose(rec.calls[0].conf, teacher_out[1])


def _recorded(n: int) -> tuple[FrontendNet, list]:
    calls = []
    for seed in range(n):
        net, args = _call_inputs(seed)
        with torch.no_grad():
            rec = CallRecorder(net, every=1, min_edges=1)
            rec(*args)
        calls += rec.calls
    return net, calls


def test_student_copies_the_encoders_and_learns_the_teacher() -> None:
    teacher, calls = _recorded(3)
    student = make_student(teacher, 16)
    assert student.config.update_dim == 16
    for a, b in zip(teacher.fnet.state_dict().values(), student.fnet.state_dict().values(),
                    strict=True):
        assert torch.equal(a, b)
    before = evaluate(student, calls)
    train_student(student, calls, DistillConfig(steps=150, lr=3e-3, warmup_steps=10))
    after = evaluate(student, calls)
    assert after["delta_l1"] < 0.5 * before["delta_l1"]
    assert after["conf_logit_l1"] < 0.5 * before["conf_logit_l1"]
    with pytest.raises(ConfigError):
        make_student(teacher, 4)
    with pytest.raises(ConfigError):
        train_student(student, [], DistillConfig(steps=1))


def test_training_resumed_from_its_state_equals_one_run() -> None:
    teacher, calls = _recorded(2)
    cfg = DistillConfig(steps=12, warmup_steps=3)
    straight = make_student(teacher, 16, seed=1)
    train_student(straight, calls, cfg)

    resumed = make_student(teacher, 16, seed=1)
    saved = {}

    def stop_at_5(step: int, metrics: dict, state: dict) -> None:
        if step == 5:
            saved.update(state=state, weights={k: v.clone() for k, v in
                                               resumed.update.state_dict().items()})
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_student(resumed, calls, cfg, on_step=stop_at_5)
    again = make_student(teacher, 16, seed=1)
    again.update.load_state_dict(saved["weights"])
    train_student(again, calls, cfg, state=saved["state"])
    for a, b in zip(straight.update.parameters(), again.update.parameters(), strict=True):
        assert torch.allclose(a, b, atol=1e-6)
    d, c = distill_terms(again, calls[0])
    assert d.requires_grad and c.requires_grad


def test_distill_command_records_trains_resumes_and_exports(tmp_path) -> None:
    """Two 2-s sequences, 6 steps: the exported student loads, is 16 wide, keeps the teacher's
    encoder and names its lineage; a second run reuses the recorded calls and the checkpoint."""
    from avio.commands.distill import main
    from avio.learning.checkpoint import default_weights_path, load_frontend, read_metadata

    out = tmp_path / "run"
    argv = ["--out", str(out), "--sequences", "2", "--seconds", "2", "--every", "6",
            "--update-dim", "16", "--steps", "6", "--threads", "1"]
    assert main(argv) == 0
    weights = out / "frontend_cpu_d16.safetensors"
    student, teacher = load_frontend(weights), load_frontend(default_weights_path())
    assert student.config.update_dim == 16
    assert torch.equal(student.inet.state_dict()["stem.0.weight"],
                       teacher.inet.state_dict()["stem.0.weight"])
    meta = read_metadata(weights)
    assert meta["distilled_from"] == "frontend_cpu.safetensors"
    assert meta["phases"][-1]["name"] == "distill to update_dim 16"
    assert meta["phases"][-1]["steps"] == 6
    assert len(list((out / "calls").glob("*.pt"))) == 2
    assert main(argv) == 0  # recorded calls and the finished checkpoint are reused
