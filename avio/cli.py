"""Shared plumbing of the command-line scripts.

Conventions every command follows (docs/conventions.md, "Command line"):
``--data PATH ...`` the input sequences, ``--frontend NAME ...`` the front ends (``learned``,
``klt``, ``oracle``), ``--json PATH`` also write the result as JSON there, ``--config FILE`` a
YAML run config (``configs/``) whose values the options given on the command line override,
``--print-config`` print the resolved config and stop. Input errors end as one
``error: <file>: <problem>`` line and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from avio.errors import AvioError
from avio.io_utils import atomic_write_text

_UNSET = object()

if TYPE_CHECKING:  # the scripts' --help stays free of the torch import
    from avio.vio.visual_odometry import VoConfig

T = TypeVar("T")


def run_main(main: Callable[[], int]) -> int:
    """``main()``, with avio's input errors printed as one line and exit code 2 (no traceback)."""
    try:
        return main()
    except AvioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def emit_json(data: object, path: str | None, indent: int = 2) -> str:
    """Print ``data`` as JSON on stdout and, with ``path`` (``--json PATH``), also write it
    there atomically: the one ``--json`` convention of the commands. Returns the text."""
    text = json.dumps(data, indent=indent)
    print(text)
    if path:
        atomic_write_text(path, text + "\n")
    return text


def add_config_args(parser: argparse.ArgumentParser) -> None:
    """``--config FILE`` and ``--print-config``, the same in every script that has a config."""
    parser.add_argument("--config", metavar="FILE",
                        help="YAML run config (see configs/); options given here override it")
    parser.add_argument("--print-config", action="store_true",
                        help="print the resolved config as YAML and stop")


def parse_given(parser: argparse.ArgumentParser, argv: list[str] | None
                ) -> tuple[argparse.Namespace, set[str]]:
    """Parse ``argv``, and say which options it gave explicitly (they override a config file).

    Options left out keep their parser defaults in the namespace, for scripts without a file.
    """
    args = parser.parse_args(argv)
    probe = argparse.Namespace(**{k: _UNSET for k in vars(args)})
    parser.parse_args(argv, namespace=probe)  # defaults are not applied over set attributes
    return args, {k for k, v in vars(probe).items() if v is not _UNSET}


def parse_config(parser: argparse.ArgumentParser, argv: list[str] | None,
                 config_from_args: Callable[[argparse.ArgumentParser, argparse.Namespace,
                                             set[str]], T]) -> tuple[T, argparse.Namespace]:
    """A script's config (its ``--config`` file, then the options given) and the options."""
    args, given = parse_given(parser, argv)
    return config_from_args(parser, args, given), args


def print_config(config: object) -> int:
    """Print ``config`` as YAML (for ``--print-config``); returns exit code 0."""
    from avio.config_io import config_yaml

    print(config_yaml(config), end="")
    return 0


def add_device_arg(parser: argparse.ArgumentParser, what: str) -> None:
    """``--device cpu|cuda``, the same in every command that runs torch work (``what`` says
    which); checked by :func:`avio.devices.resolve_device` (no CUDA: one error line)."""
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                        help=f"where {what} runs (default %(default)s; cuda: built and tested "
                             "on CPU only, not yet run on a GPU; GTSAM stays on the CPU)")


def add_bag_args(parser: argparse.ArgumentParser, groundtruth: bool = False) -> None:
    """``--image-topic``, ``--imu-topic`` and ``--gt-topic`` of a ROS bag, the same in every
    command that reads sequences; with ``groundtruth`` also ``--groundtruth FILE`` (commands of
    one sequence). :func:`sequence_kwargs` turns them into ``open_sequence`` arguments."""
    parser.add_argument("--image-topic", default=None,
                        help="ROS bag: image topic (default: the bag's only image topic)")
    parser.add_argument("--imu-topic", default=None,
                        help="ROS bag: IMU topic (default: the bag's only IMU topic)")
    parser.add_argument("--gt-topic", default=None,
                        help="ROS bag: ground-truth pose topic (PoseStamped, TransformStamped "
                             "or Odometry; default: none)")
    if groundtruth:
        parser.add_argument("--groundtruth", default=None, metavar="FILE",
                            help="ground truth: ASL data.csv or TUM .txt (default: an ASL "
                                 "folder's own)")


def sequence_kwargs(args: argparse.Namespace) -> dict[str, str | None]:
    """The ``open_sequence`` keyword arguments of :func:`add_bag_args`' options."""
    kw = {"image_topic": args.image_topic, "imu_topic": args.imu_topic,
          "gt_topic": args.gt_topic}
    if hasattr(args, "groundtruth"):
        kw["groundtruth"] = args.groundtruth
    return kw


def add_learned_frontend_args(parser: argparse.ArgumentParser, iterations_help: str,
                              tracking: bool = True) -> None:
    """``--weights``, ``--iterations`` and ``--input-size`` of the learned front end, the same in
    every script that runs it; with ``tracking`` also ``--encoder-runtime``, ``--edge-reuse-px``
    and ``--precision`` (what a tracking loop's speed depends on)."""
    parser.add_argument("--weights", default=None,
                        help="learned: front-end safetensors (default: the shipped ones)")
    parser.add_argument("--iterations", type=int, default=1, help=iterations_help)
    parser.add_argument("--input-size", type=int, nargs=2, default=None, metavar=("W", "H"),
                        help="learned: largest image the network sees (default: the weights'; "
                             "larger frames are shrunk, smaller ones used as they are)")
    if not tracking:
        return
    parser.add_argument("--encoder-runtime", choices=("onnx", "torch"), default=None,
                        help="learned: what runs the frozen image encoder (default: onnx, ONNX "
                             "Runtime, about 2x faster on a CPU; torch on --device cuda)")
    parser.add_argument("--edge-reuse-px", type=float, default=None,
                        help="learned: keep an edge's correlation while its start moves at most "
                             "this many pixels (default 0: every edge is read afresh each frame; "
                             "2 is ~1.2x faster on MH_01 and less accurate, docs/speed.md)")
    parser.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto",
                        help="learned: the per-edge networks' float type (default %(default)s: "
                             "bfloat16 where the CPU computes it natively or the GPU supports "
                             "it, else float32)")


def add_tracking_args(parser: argparse.ArgumentParser) -> None:
    """``--patches``, ``--updates`` and ``--confidence-power`` of the odometry loop, the same in
    every script that tracks (defaults from :class:`VoConfig`)."""
    from avio.vio.visual_odometry import VoConfig

    parser.add_argument("--patches", type=int, default=VoConfig.patches_per_frame,
                        help="patches per frame (default %(default)s)")
    parser.add_argument("--updates", type=int, default=VoConfig.updates,
                        help="front end + solver rounds per frame (default %(default)s)")
    parser.add_argument("--confidence-power", type=float, default=None,
                        help="solver weight = front-end confidence ** this (default: the front "
                             "end's own, learned 3, KLT 1)")


def tracking_config(args: argparse.Namespace, **fields: object) -> VoConfig:
    """The :class:`VoConfig` of :func:`add_tracking_args`' options plus ``fields``."""
    from avio.vio.visual_odometry import VoConfig

    return VoConfig(patches_per_frame=args.patches, updates=args.updates,
                    confidence_power=args.confidence_power, **fields)
