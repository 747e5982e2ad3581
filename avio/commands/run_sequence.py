"""Main job: track a sequence with monocular visual-inertial odometry and write its trajectory.

With no arguments it renders (or reuses) the built-in synthetic sequence and tracks it with the
shipped front-end weights, the bias GRU and the GTSAM sliding window. Outputs in --out:
trajectory.txt (TUM, every frame, body = IMU frame, metric, world z up), keyframes.csv
(keyframe poses, velocities, biases), summary.json, trajectory.png (with ground truth), the
map (points.ply: the converged keyframe patches, avio.vio.keyframe_map; map.png its top view)
and the config used (config.yaml). ``--viewer`` shows the run live in rerun, ``--rerun-save
run.rrd`` records it (avio.viewer; the extra avio[viewer]). ``--mode vo`` runs the
visual-only odometry (scale-free: judge it by the Sim(3) ATE).

  python scripts/run_sequence.py
  python scripts/run_sequence.py --data ../shared/data/euroc/MH_01_easy_frames_100-699
  python scripts/run_sequence.py --config configs/run/default.yaml --backend torch
  python scripts/run_sequence.py --backend torch --device cuda   (built, not yet run on a GPU)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import sys
from pathlib import Path

from avio.cli import add_bag_args, add_device_arg, add_learned_frontend_args, sequence_kwargs
from avio.data.default_sequence import DEFAULT_PRESET, DEFAULT_SECONDS, DEFAULT_SEED

MODES = ("vio", "vo")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="ASL folder or ROS bag (default: the built-in synthetic one)")
    ap.add_argument("--calib", help="sensor.yaml / camchain (needed for a ROS bag)")
    add_bag_args(ap, groundtruth=True)
    ap.add_argument("--preset", default=DEFAULT_PRESET, help="preset of the default sequence")
    ap.add_argument("--seconds", type=float, default=DEFAULT_SECONDS)
    ap.add_argument("--seed", type=int, default=None,
                    help=f"seed of the default sequence (default {DEFAULT_SEED}) and of the "
                         "patch choice (default: the config's)")
    ap.add_argument("--config", help="YAML file of tracking options (a VioConfig; see configs/)")
    ap.add_argument("--mode", choices=MODES, default="vio")
    ap.add_argument("--backend", choices=("gtsam", "torch"), default=None,
                    help="VIO window solver (default: the config's, gtsam)")
    ap.add_argument("--imu-bias", choices=("learned", "random-walk"), default=None,
                    help="learned: bias GRU + learned-bias prior; random-walk: "
                         "CombinedImuFactor (default: the config's, learned)")
    ap.add_argument("--bias-weights", default=None, help="bias GRU weights (.safetensors)")
    ap.add_argument("--frontend", choices=("learned", "klt"), default="learned")
    add_learned_frontend_args(ap, "learned: network calls per round (each re-reads the "
                                  "correlation at the previous call's targets)")
    ap.add_argument("--start", type=int, default=0, help="first frame")
    ap.add_argument("--max-frames", type=int, default=None, help="track at most this many")
    ap.add_argument("--patches", type=int, default=None, help="patches per frame")
    ap.add_argument("--updates", type=int, default=None, help="front end + solver rounds")
    ap.add_argument("--skip-flow-frac", type=float, default=None, metavar="FRAC",
                    help="VIO: leave out frames whose predicted motion is below this fraction "
                         "of the image width (0: track every frame; VioConfig.skip_flow_frac)")
    ap.add_argument("--confidence-power", type=float, default=None,
                    help="solver weight = confidence ** this (default: the front end's own)")
    ap.add_argument("--learn", default=None, metavar="MODULES",
                    help="learn online while tracking: visual, imu or visual,imu (the adapted "
                         "weights are written to --out; scripts/adapt.py replays epochs)")
    ap.add_argument("--learn-from", type=int, default=0, metavar="FRAME",
                    help="frame at which learning starts (default 0)")
    ap.add_argument("--learn-until", type=int, default=None, metavar="FRAME",
                    help="frame at which learning stops (default: the end)")
    ap.add_argument("--learning-preset", default="cpu", help="learning schedule: cpu or paper")
    ap.add_argument("--no-gate", action="store_true",
                    help="--learn without the safety gate: learn on every frame and export what "
                         "was learned (default: the gate's held-out frames are not learned from, "
                         "and the weights are exported only if frozen passes before and after "
                         "learning show it helped on them)")
    ap.add_argument("--out", default=None, help="output folder (default: outputs/<name>_<fe>)")
    ap.add_argument("--json", metavar="PATH",
                    help="also write summary.json here; '-': print it on stdout (the human "
                         "lines then go to stderr)")
    ap.add_argument("--threads", type=int, default=2,
                    help="torch CPU threads at most: fewer while other processes keep cores "
                         "busy (checked every 20 frames)")
    ap.add_argument("--fixed-threads", action="store_true",
                    help="keep --threads torch threads whatever else runs")
    add_device_arg(ap, "the learned front end, the torch window solver, the bias GRU and the "
                       "online learning")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--viewer", action="store_true",
                    help="show the run live in a spawned rerun viewer (needs a display and "
                         "avio[viewer])")
    ap.add_argument("--rerun-save", metavar="FILE.rrd", default=None,
                    help="record the run for rerun into this file (open it with 'rerun FILE')")
    return ap.parse_args(argv)


def build_config(args: argparse.Namespace):  # noqa: ANN201 - VioConfig (lazy import)
    """The VioConfig of --config, with the command line's explicit options on top."""
    from avio.config_io import load_config
    from avio.vio.visual_inertial import VioConfig

    cfg = load_config(args.config, VioConfig) if args.config else VioConfig()
    track = {k: v for k, v in (("patches_per_frame", args.patches), ("updates", args.updates),
                               ("confidence_power", args.confidence_power),
                               ("seed", args.seed)) if v is not None}
    top = {k: v for k, v in (("backend", args.backend), ("imu_bias", args.imu_bias),
                             ("skip_flow_frac", args.skip_flow_frac)) if v is not None}
    return dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, **track), **top)


def _learning(args: argparse.Namespace, frontend: object, bias_net: object):  # noqa: ANN202
    """The online learner of ``--learn``, its start/stop frames, the bias network it trains (a
    fresh, untrained one unless --bias-weights gave one) and the front end to track with (with
    the learned refiner after the network when the schedule adapts the refiner)."""
    from avio.errors import ConfigError
    from avio.learning.bias_net import BiasNet
    from avio.learning.online import OnlineLearner, learning_preset

    modules = tuple(m for m in args.learn.split(",") if m)
    if "imu" in modules and args.mode != "vio":
        raise ConfigError("--learn imu needs --mode vio")
    if "imu" in modules and args.imu_bias == "random-walk":
        raise ConfigError("--learn imu learns the bias GRU: use --imu-bias learned")
    if "visual" in modules and not hasattr(frontend, "predict_differentiable"):
        raise ConfigError("--learn visual needs the learned front end")
    if bias_net is None and "imu" in modules:
        bias_net = BiasNet().to(args.device)
    schedule = learning_preset(args.learning_preset)
    visual = None
    if "visual" in modules:
        if schedule.visual_params == "refiner":  # the network stays the pre-trained one
            from avio.frontend.refined import RefinedFrontend
            from avio.learning.refiner import PhotometricRefiner

            frontend = RefinedFrontend(frontend, PhotometricRefiner())
            visual = frontend.refiner
        else:
            visual = frontend.net.update
    learner = OnlineLearner(visual, bias_net if "imu" in modules else None, config=schedule)
    switches = {args.learn_from: modules}
    if args.learn_until is not None:
        if args.learn_until <= args.learn_from:
            raise ConfigError("--learn-until must come after --learn-from")
        switches[args.learn_until] = ()
    return learner, switches, bias_net, frontend


def _judge_learned(seq: object, learner: object, frontend: object, bias_net: object,
                   before: tuple, config: object, args: argparse.Namespace) -> dict:
    """The safety gate of ``--learn``: frozen passes of the system before learning (the
    networks as they were, ``before``) and after it, compared on the held-out frames."""
    import dataclasses as dc

    from avio.vio.adaptive import AdaptConfig, Predictors, judge_learned

    learner.stop()
    net0, bias0 = before
    refiner = getattr(frontend, "refiner", None)
    cfg = AdaptConfig(mode=args.mode, vio=config, max_frames=args.max_frames,
                      seed=config.tracking.seed, modules=("visual",))
    after = Predictors(frontend.net, bias_net if bias_net is not None else bias0, Path("."), {},
                       refiner if learner.visual is not None else None, device=args.device)
    pre = dc.replace(after, net=net0, bias_net=bias0, refiner=None)
    return judge_learned(seq, pre, after, cfg, config.imu_bias == "learned",
                         progress=not args.no_progress)


def _save_learned(learner: object, frontend: object, bias_net: object, out: Path,
                  args: argparse.Namespace, gate: dict | None = None) -> dict:
    """Write the weights learned online into ``out`` (unless the ``gate`` kept nothing:
    then none, and stale ones are removed); what was learned, for summary.json."""
    from avio.learning.checkpoint import export_weights

    learner.stop()
    info = {"learned": learner.stats.summary(), "modules": sorted(learner.modules_ever),
            "gate": gate}
    if gate is not None and not gate["keep"]:
        for name in ("refiner_adapted.safetensors", "frontend_adapted.safetensors",
                     "bias_adapted.safetensors"):
            # the weights, and their metadata as export_weights (.json) and module_file
            # (.safetensors.json) name it
            for stale in (out / name, (out / name).with_suffix(".json"), out / f"{name}.json"):
                stale.unlink(missing_ok=True)
        return info
    refiner = getattr(frontend, "refiner", None)
    if learner.visual is not None and refiner is not None:
        path = out / "refiner_adapted.safetensors"
        refiner.save(path)
        info["refiner_weights"] = str(path)
    elif learner.visual is not None:
        path = out / "frontend_adapted.safetensors"
        export_weights(frontend.net, path, {"phase_name": "online (run_sequence --learn)",
                                            "init_weights": Path(args.weights).name
                                            if args.weights else "shipped"})
        info["frontend_weights"] = str(path)
    if learner.imu is not None:
        path = out / "bias_adapted.safetensors"
        bias_net.save(path)
        info["bias_weights"] = str(path)
    return info


def _reused_fraction(frontend: object) -> float | None:
    """Fraction of the predicted edges whose correlation was reused (learned front end)."""
    cache = getattr(frontend, "edge_cache", None)
    return cache.hits / cache.edges if cache is not None and cache.edges else None


def _viewer(args: argparse.Namespace, seq: object, collector: object):  # noqa: ANN202
    """The rerun listener of --viewer / --rerun-save; None without them."""
    if not (args.viewer or args.rerun_save):
        return None
    from avio.viewer import open_rerun  # the optional extra avio[viewer]: only when asked for

    return open_rerun(seq.camera, seq.T_bc, seq.image, collector, spawn=args.viewer,
                      save=args.rerun_save)


def _write_map(collector: object, seq: object, est: object, out: Path, align: str,
               title: str | None) -> dict:
    """points.ply (the converged map, grey from the keyframe images) and, with a ``title``,
    map.png; the map's entry of summary.json."""
    from avio.data.ply import write_ply
    from avio.eval.plot import plot_map
    from avio.eval.trajectory import Trajectory

    collector.finish()
    times = seq.frame_times_ns
    points = collector.points(lambda t_ns: seq.image(int(times.searchsorted(t_ns))))
    ply = write_ply(out / "points.ply", points.xyz, points.grey,
                    comments=("avio map: converged keyframe patches, world frame",))
    info = {"points": len(points), "keyframes": collector.keyframes, "ply": str(ply),
            "criteria": dataclasses.asdict(collector.cfg)}
    if title is not None:
        gt = Trajectory.from_groundtruth(seq.groundtruth) if seq.groundtruth is not None else None
        info["plot"] = str(plot_map(out / "map.png", points.xyz, est, gt, align, title))
    return info


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.viewer:  # before anything loads: without a display, one line and exit 2
        from avio.viewer import check_display

        check_display()

    from avio.config_io import config_to_dict, write_config_yaml
    from avio.data import open_sequence
    from avio.data.default_sequence import ensure_default_sequence
    from avio.devices import resolve_device
    from avio.eval.odometry import evaluate_run, save_trajectory, write_keyframes
    from avio.eval.trajectory import Trajectory
    from avio.io_utils import atomic_write_text
    from avio.learning.bias_net import BiasNet
    from avio.threads import ThreadGovernor, set_threads
    from avio.vio.keyframe_map import MapCollector
    from avio.vio.run import (
        combine_listeners,
        make_frontend,
        run_visual_inertial,
        run_visual_odometry,
    )
    from avio.vio.visual_odometry import VoConfig

    resolve_device(args.device)  # no CUDA: one error line before anything loads
    set_threads(args.threads)
    config = build_config(args)
    frontend = make_frontend(args.frontend, args.weights, args.iterations,
                             input_size=args.input_size, encoder_runtime=args.encoder_runtime,
                             edge_reuse_px=args.edge_reuse_px,
                             precision=args.precision, device=args.device)
    bias_net = BiasNet.load(args.bias_weights).to(args.device) if args.bias_weights else None
    learner, switches, before = None, None, None
    if args.learn:
        import copy

        before = (copy.deepcopy(frontend.net), copy.deepcopy(bias_net)
                  if bias_net is not None else BiasNet())
        learner, switches, bias_net, frontend = _learning(args, frontend, bias_net)
    if args.data is None:
        seed = DEFAULT_SEED if args.seed is None else args.seed
        path, gen = ensure_default_sequence(args.preset, args.seconds, seed)
        print(f"default sequence: {path}" + (" (rendered now)" if gen else " (reused)"),
              file=sys.stderr)
    else:
        path = Path(args.data)
    out = Path(args.out) if args.out else Path("outputs") / f"{Path(path).name}_{args.frontend}"
    write_config_yaml(config, out / "config.yaml",
                      "Tracking options of this run; rerun it with --config <this file>")
    vio = args.mode == "vio"
    metrics = None
    with open_sequence(path, calib=args.calib, start=args.start, **sequence_kwargs(args)) as seq:
        collector = MapCollector()
        viewer = _viewer(args, seq, collector)
        governor = None if args.fixed_threads else ThreadGovernor(args.threads)
        on_frame = combine_listeners(collector.on_frame, viewer.on_frame if viewer else None,
                              governor)
        if learner is not None and not args.no_gate:
            from avio.learning.gate import gated_switches

            n = len(seq) if args.max_frames is None else min(len(seq), args.max_frames)
            switches = gated_switches(n, tuple(m for m in args.learn.split(",") if m),
                                      args.learn_from, args.learn_until)
        if vio:
            result = run_visual_inertial(seq, frontend, config, args.max_frames,
                                         progress=not args.no_progress, bias_net=bias_net,
                                         learning=learner, switches=switches, on_frame=on_frame,
                                         device=args.device)
        else:
            # Visual only keeps its own keyframing (no IMU: the gap is unbounded, VoConfig's
            # default; the VIO config's gap of 3 would change the VO numbers).
            vo_cfg = dataclasses.replace(config.tracking,
                                         max_keyframe_gap=VoConfig.max_keyframe_gap)
            result = run_visual_odometry(seq, frontend, vo_cfg, args.max_frames,
                                         progress=not args.no_progress, learning=learner,
                                         switches=switches, on_frame=on_frame)
        traj_path = save_trajectory(result, out / "trajectory.txt")
        fps = result["frames"] / result["wall_s"]
        summary = {
            "mode": args.mode, "backend": config.backend if vio else "torch-visual",
            "frontend": args.frontend, "imu_bias": config.imu_bias if vio else None,
            "init": result.get("init"),
            "reinitialisations": len(result.get("reinitialisations", [])),
            "ate_rmse_se3_m": None, "ate_rmse_sim3_m": None, "scale_error": None,
            "fps": fps, "wall_s": result["wall_s"], "prepare_s": result["prepare_s"],
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "threads": {"max": args.threads,
                        "changes": [] if governor is None else governor.changes},
            "sequence": seq.summary(), "config": config_to_dict(config),
            "network_input_size": getattr(frontend, "input_size", None),
            "encoder_runtime": getattr(frontend, "encoder_runtime", None),
            "edge_reuse_px": getattr(frontend, "edge_reuse_px", None),
            "precision": getattr(frontend, "precision", None),
            "device": args.device,
            "edges_reused_frac": _reused_fraction(frontend),
            "tracking": {"frames": result["frames"], "timing": result["timing"],
                         "trajectory": str(traj_path)},
        }
        if vio:
            summary["init_attempts"] = result["init_attempts"]
            summary["reinitialisation_log"] = result["reinitialisations"]
            summary["bootstrap_restarts"] = result["bootstrap_restarts"]
            summary["zero_velocity_frames"] = result["zero_velocity_frames"]
            summary["skipped_frames"] = result["skipped_frames"]
            write_keyframes(out / "keyframes.csv", result["keyframes"])
        if learner is not None:
            gate = (None if args.no_gate else
                    _judge_learned(seq, learner, frontend, bias_net, before, config, args))
            summary["learning"] = _save_learned(learner, frontend, bias_net, out, args, gate)
        est = Trajectory(result["t_ns"], result["p_wb"], result["R_wb"])
        summary["map"] = _write_map(collector, seq, est, out, "se3" if vio else "sim3",
                                    None if args.no_plot else f"{Path(path).name}, map, "
                                    f"{args.mode.upper()}, {args.frontend} front end")
        if viewer is not None:
            gt = (Trajectory.from_groundtruth(seq.groundtruth)
                  if seq.groundtruth is not None else None)
            viewer.finish(est, gt, "se3" if vio else "sim3", collector.points().xyz)
            viewer.close()
            summary["rerun"] = {"frames": viewer.frames, "file": args.rerun_save}
        metrics = evaluate_run(result, seq)
        if metrics is not None:
            summary["metrics"] = metrics
            summary["ate_rmse_se3_m"] = metrics["ate_se3"]["rmse"]
            summary["ate_rmse_sim3_m"] = metrics["ate_sim3"]["rmse"]
            summary["scale_error"] = abs(float(metrics["ate_sim3"]["scale"]) - 1.0)
            if not args.no_plot:
                from avio.eval.plot import plot_trajectory

                align = "se3" if vio else "sim3"
                png = plot_trajectory(out / "trajectory.png", est,
                                      Trajectory.from_groundtruth(seq.groundtruth), align,
                                      f"{Path(path).name}, {args.mode.upper()}, "
                                      f"{args.frontend} front end")
                summary["plot"] = str(png)
    text = json.dumps(summary, indent=2, default=str)
    atomic_write_text(out / "summary.json", text + "\n")
    if args.json == "-":
        print(text)
    elif args.json:
        atomic_write_text(args.json, text + "\n")
    print("\n".join(report_lines(summary, out)), file=sys.stderr if args.json == "-" else None)
    return 0


def report_lines(summary: dict, out: Path) -> list[str]:
    """What a user reads after a run: the sequence, the initialisation, the accuracy, the
    speed and where the files went (the full record is summary.json)."""
    seq = summary["sequence"]
    n, total = summary["tracking"]["frames"], seq["frames"]
    skipped = summary.get("skipped_frames")
    lines = [f"sequence  {Path(seq['path']).name}: "
             + (f"{n} frames" if n == total else f"{n} of {total} frames")
             + f" ({seq['duration_s']:.1f} s"
             + (f"; {skipped} barely moved, not tracked" if skipped else "") + "), "
             f"{summary['mode'].upper()}, {summary['frontend']} front end"
             + (f", {summary['backend']} window" if summary["mode"] == "vio" else "")]
    if summary["mode"] == "vio":
        init = summary.get("init")
        lines.append("init      " + (f"{init['kind']} at frame {init['frame']} "
                                      f"({init['t_s']:.2f} s)" if init else "never initialised")
                     + f", {summary['reinitialisations']} re-initialisations"
                     + (f", visual bootstrap restarted {len(restarts)}x"
                        if (restarts := summary.get("bootstrap_restarts")) else ""))
    metrics = summary.get("metrics")
    if metrics is not None:
        se3, sim3 = metrics["ate_se3"], metrics["ate_sim3"]
        after = metrics.get("ate_se3_from_init")
        lines.append(f"ATE       SE(3) {se3['rmse']:.4f} m over {se3['n']} poses"
                     + (f" ({after['rmse']:.4f} m from the initialisation on)" if after else "")
                     + f", Sim(3) {sim3['rmse']:.4f} m, scale error "
                     f"{100 * summary['scale_error']:.1f} %")
    else:
        lines.append("ATE       no ground truth")
    lines.append(f"speed     {summary['fps']:.1f} frames/s (tracking {summary['wall_s']:.1f} s, "
                 f"start-up {summary['prepare_s']:.1f} s), peak memory "
                 f"{summary['peak_rss_mb']:.0f} MB")
    files = sorted(p.name for p in out.iterdir() if p.is_file())
    lines.append(f"outputs   {out}{'' if str(out).endswith('/') else '/'}: {', '.join(files)}")
    return lines


def cli() -> None:
    """Console entry point ``avio-run``."""
    from avio.cli import run_main

    sys.exit(run_main(main))
