"""Distil the front end's correspondence predictor into a narrower, faster one.

The teacher (default: the shipped weights) tracks synthetic training sequences in the VIO
(rendered into OUT/data, seeds 300+, the pre-training textures; never a held-out or real
sequence); every --every-th network call is recorded (OUT/calls). A student predictor
--update-dim wide is trained to give the teacher's outputs on those calls; the last sequence's
calls are held out for validation. The encoders are copied. Progress every 100 steps; a
checkpoint every 500 (OUT/distill_state.pt), so a killed run resumes where it was.

  avio-distill --out runs/distill64 --update-dim 64 --export runs/frontend_cpu_d64.safetensors
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from avio.cli import emit_json, run_main

TRAIN_TEXTURES = ("camera,astronaut,grass,gravel,coffee,rocket,text,moon,page,coins,"
                  "hubble_deep_field,immunohistochemistry")  # scripts/make_pretrain_data.sh
_SCENES = ("room", "hall", "corridor", "random")
_LIGHT = (0.6, 1.0, 1.3, 0.8, 1.15, 0.7, 1.2, 0.9)
_AGGR = (0.9, 1.1, 1.3, 1.0, 1.4, 0.8, 1.2, 1.0)


def training_sequences(n: int, seconds: float) -> list[tuple[str, dict]]:
    """Names and ``generate_sequence`` arguments of the ``n`` recording sequences: both presets,
    the four scenes, 752x480 and 376x240 in turn, seeds 300 + i."""
    out = []
    for i in range(n):
        preset = ("euroc_like", "tumvi_like")[i % 2]
        scene = _SCENES[(i // 2) % 4]
        w, h = ((752, 480), (376, 240))[(i // 4) % 2]
        args = {"preset": preset, "seconds": seconds, "seed": 300 + i, "width": w, "height": h,
                "scene": scene, "texture_set": TRAIN_TEXTURES, "light_level": _LIGHT[i % 8],
                "light_change": 0.2 * (i % 3), "aggressiveness": _AGGR[i % 8]}
        out.append((f"{preset}_{scene}_{w}_s{300 + i}", args))
    return out


def build_parser() -> argparse.ArgumentParser:
    from avio.learning.distill import DistillConfig

    d = DistillConfig
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", required=True, help="run folder (data, recorded calls, checkpoint)")
    p.add_argument("--teacher", default=None, help="teacher weights (default: the shipped ones)")
    p.add_argument("--update-dim", type=int, default=64, help="width of the student predictor")
    p.add_argument("--sequences", type=int, default=8, help="recording sequences (>= 2)")
    p.add_argument("--seconds", type=float, default=15.0, help="length of each")
    p.add_argument("--every", type=int, default=4, help="record every n-th network call")
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--conf-weight", type=float, default=d.conf_weight)
    p.add_argument("--delta-conf-power", type=float, default=d.delta_conf_power,
                   help="weigh delta errors by the teacher's confidence to this power")
    p.add_argument("--init-student", default=None,
                   help="start the student from these weights (same update_dim)")
    p.add_argument("--record-with", default=None,
                   help="track with these (student) weights while the teacher labels the calls "
                        "(a DAgger round; combine with --init-student)")
    p.add_argument("--warmup-steps", type=int, default=d.warmup_steps)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--export", default=None,
                   help="weights file to write (default OUT/frontend_<preset>_d<dim>.safetensors)")
    p.add_argument("--no-resume", action="store_true", help="start training afresh")
    p.add_argument("--json", metavar="PATH", help="also write the final metrics here")
    return p


def _record(out: Path, teacher_path: Path, seqs: list[tuple[str, dict]], every: int,
            driver: Path | None = None) -> dict:
    """Render (if missing) and track each sequence with the teacher (or with ``driver``'s
    predictor, the teacher labelling), keeping its calls; returns name -> list of
    RecordedCall (cached in OUT/calls/<name>.pt)."""
    from avio.data import open_sequence
    from avio.data.synthetic.generate import generate_sequence
    from avio.frontend.learned import LearnedFrontend
    from avio.learning.checkpoint import load_checkpoint, load_frontend, save_checkpoint
    from avio.learning.distill import CallRecorder, RecordedCall
    from avio.vio.run import run_visual_inertial

    calls = {}
    for k, (name, args) in enumerate(seqs):
        tag = f"_by_{driver.stem}" if driver is not None else ""
        cache = out / "calls" / f"{name}_every{every}{tag}.pt"
        if cache.is_file():
            calls[name] = [RecordedCall(**c) for c in load_checkpoint(cache)["calls"]]
            print(f"[{k + 1}/{len(seqs)}] {name}: {len(calls[name])} calls (recorded before)",
                  file=sys.stderr)
            continue
        path = out / "data" / name
        if not (path / "mav0" / "synthetic.yaml").is_file():
            args = dict(args)
            generate_sequence(path, args.pop("preset"), args.pop("seconds"), args.pop("seed"),
                              overwrite=True, progress=False, **args)
        t0 = time.perf_counter()
        net = load_frontend(teacher_path)
        frontend = LearnedFrontend(net=net, edge_reuse_px=0.0)  # every call goes through predict
        recorder = CallRecorder(net, every=every,
                                student=load_frontend(driver) if driver is not None else None)
        net.predict = recorder  # instance attribute: the frontend's calls come here
        with open_sequence(path) as seq:
            run_visual_inertial(seq, frontend, progress=False)
        calls[name] = recorder.calls
        save_checkpoint(cache, {"calls": [dataclasses.asdict(c) for c in recorder.calls]})
        n_edges = sum(c.edges for c in recorder.calls)
        print(f"[{k + 1}/{len(seqs)}] {name}: {len(recorder.calls)} of {recorder.seen} calls, "
              f"{n_edges} edges, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return calls


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    from avio.errors import ConfigError
    from avio.learning.checkpoint import (
        default_weights_path,
        export_weights,
        load_checkpoint,
        load_frontend,
        phase_lineage,
        read_metadata,
        save_checkpoint,
    )
    from avio.learning.distill import DistillConfig, evaluate, make_student, train_student
    from avio.threads import set_threads

    if a.sequences < 2:
        raise ConfigError(f"--sequences must be >= 2 (one is held out), got {a.sequences}")
    set_threads(a.threads)
    out = Path(a.out)
    teacher_path = Path(a.teacher) if a.teacher else default_weights_path()
    teacher = load_frontend(teacher_path)
    cfg = DistillConfig(steps=a.steps, lr=a.lr, conf_weight=a.conf_weight, seed=a.seed,
                        warmup_steps=a.warmup_steps, delta_conf_power=a.delta_conf_power)
    seqs = training_sequences(a.sequences, a.seconds)
    calls = _record(out, teacher_path, seqs, a.every)
    if a.record_with:  # the student's own states join the teacher's
        more = _record(out, teacher_path, seqs, a.every, Path(a.record_with))
        calls = {n: calls[n] + more[n] for n in calls}
    names = [n for n, _ in seqs]
    train = [c for n in names[:-1] for c in calls[n]]
    val = calls[names[-1]]
    student = make_student(teacher, a.update_dim, a.seed)
    if a.init_student:
        init = load_frontend(a.init_student)
        if init.config.update_dim != a.update_dim:
            raise ConfigError(f"{a.init_student}: update_dim {init.config.update_dim}, "
                              f"expected {a.update_dim}")
        student.update.load_state_dict(init.update.state_dict())
    ckpt = out / "distill_state.pt"
    state = None
    if ckpt.is_file() and not a.no_resume:
        saved = load_checkpoint(ckpt)
        same = saved.get("config") == dataclasses.asdict(cfg)
        if same and saved.get("update_dim") == a.update_dim:
            student.update.load_state_dict(saved["student"])
            state = saved["train"]
            print(f"resumed at step {state['step']}", file=sys.stderr)
    before = evaluate(student, val)
    t_start = time.perf_counter()

    def on_step(step: int, metrics: dict, st: dict) -> None:
        if step % 100 == 0 or step == cfg.steps:
            rate = (time.perf_counter() - t_start) / max(1, step - start_step)
            print(f"step {step}/{cfg.steps} loss {metrics['loss']:.4f} "
                  f"(delta {metrics['delta_l1']:.4f} px, conf logit {metrics['conf_logit_l1']:.4f})"
                  f" lr {metrics['lr']:.2e}, {rate * (cfg.steps - step) / 60:.1f} min left",
                  file=sys.stderr)
        if step % 500 == 0 or step == cfg.steps:
            save_checkpoint(ckpt, {"update_dim": a.update_dim, "config": dataclasses.asdict(cfg),
                                   "student": student.update.state_dict(), "train": st})

    start_step = state["step"] if state else 0
    state = train_student(student, train, cfg, state, on_step)
    after = evaluate(student, val)
    teacher_meta = read_metadata(teacher_path)
    run = {"steps": state["step"], "planned_steps": cfg.steps,
           "wall_seconds": round(state["wall_s"], 1), "final": after,
           "init_weights": Path(a.init_student).name if a.init_student else teacher_path.name,
           "train_config": cfg}
    info = {"distilled_from": teacher_path.name, "distill_sequences": [n for n, _ in seqs],
            "distill_validation": {"sequence": names[-1], "before": before, "after": after},
            **phase_lineage(run, f"distill to update_dim {a.update_dim}", init=teacher_meta)}
    export = Path(a.export) if a.export else (
        out / f"frontend_{teacher.config.name}_d{a.update_dim}.safetensors")
    export_weights(student, export, info)
    emit_json({"weights": str(export), "train_calls": len(train), "val_calls": len(val),
               "val_before": before, "val_after": after, "steps": state["step"],
               "wall_s": round(state["wall_s"], 1)}, a.json)
    return 0


def cli() -> None:
    """Console entry point ``avio-distill``."""
    sys.exit(run_main(main))
