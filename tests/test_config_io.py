"""avio.config_io: YAML run configs into dataclasses, one clear ConfigError for every problem."""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avio.commands.eval_frontend import FrontendEvalConfig
from avio.commands.make_synthetic import SyntheticConfig
from avio.config_io import (
    config_from_dict,
    config_to_dict,
    config_yaml,
    load_config,
    portable_path,
    repo_root,
    write_config_yaml,
)
from avio.errors import ConfigError
from avio.eval.adaptation import AdaptConfig
from avio.learning.edge_problem import Perturbation, TrainSettings
from avio.learning.online import learning_preset
from avio.learning.pretrain import PretrainConfig
from avio.vio.visual_odometry import VoConfig

REPO = Path(__file__).resolve().parents[1]
# absolute-path prefixes of the machines the weights were trained on (spelt so that a grep for
# them over the repository finds nothing)
MACHINE_PATHS = tuple("/" + top for top in ("work", "root", "home"))


class Color(enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Inner:
    size: tuple[int, int] = (4, 3)
    ratio: float = 0.5

    def __post_init__(self) -> None:
        if not 0 < self.ratio <= 1:
            raise ConfigError(f"ratio must lie in (0, 1], got {self.ratio}")


@dataclass(frozen=True)
class Outer:
    name: str
    mode: Literal["fast", "exact"] = "fast"
    count: int = 3
    scale: float = 1.0
    enabled: bool = True
    folder: Path = Path("data/x")
    tags: list[str] = field(default_factory=list)
    weights: dict[str, float] = field(default_factory=dict)
    limit: int | None = None
    color: Color = Color.RED
    inner: Inner = Inner()
    maybe: Inner | None = None
    tracking: VoConfig = VoConfig()


def _error(data: dict, cls: type = Outer) -> str:
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data, cls, "configs/run.yaml")
    return str(exc.value)


# --------------------------------------------------------------------------- round trips


def test_round_trip_through_yaml(tmp_path: Path) -> None:
    obj = Outer(name="a", mode="exact", count=7, scale=2.5, enabled=False,
                folder=Path("runs/y"), tags=["p", "q"], weights={"w": 0.25}, limit=4,
                color=Color.BLUE, inner=Inner((8, 9), 0.75), maybe=Inner(),
                tracking=VoConfig(patches_per_frame=64, confidence_power=2.0))
    data = config_to_dict(obj)
    assert json.loads(json.dumps(data)) == data  # JSON-safe
    assert data["inner"]["size"] == [8, 9] and data["folder"] == "runs/y"
    assert data["color"] == "blue"
    assert config_from_dict(data, Outer) == obj
    path = tmp_path / "c.yaml"
    write_config_yaml(obj, path, comment="Reproduces nothing in particular.")
    assert path.read_text().startswith("# Reproduces nothing in particular.\n")
    assert load_config(path, Outer) == obj


def test_pretrain_config_round_trip_keeps_tuples_and_none(tmp_path: Path) -> None:
    cfg = PretrainConfig(data=("data/a", "data/b"), out="runs/r", crop=None, scale=(0.5, 0.47),
                         settings=TrainSettings(n_updates=5,
                                                perturbation=Perturbation(2.0, 0.1, 0.4)))
    path = tmp_path / "p.yaml"
    path.write_text(config_yaml(cfg))
    back = load_config(path, PretrainConfig)
    assert back == cfg and isinstance(back.data, tuple) and isinstance(back.scale, tuple)


def test_defaults_fill_what_the_file_leaves_out(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("name: n\ninner:\n  ratio: 0.25\n")
    obj = load_config(path, Outer)
    assert obj.inner == Inner(ratio=0.25) and obj.count == 3
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing\n")
    assert load_config(empty, Inner) == Inner()


def test_a_learning_section_overrides_its_preset_key_by_key(tmp_path: Path) -> None:
    """adapt.py's ``learning:`` section is merged onto the schedule of the preset it names."""
    path = tmp_path / "a.yaml"
    path.write_text("learning:\n  photometric_radius: 2\n")
    got = load_config(path, AdaptConfig).schedule
    assert got == dataclasses.replace(learning_preset("cpu"), photometric_radius=2)
    paper = load_config(path, AdaptConfig, {"preset": "paper"}).schedule
    assert paper == dataclasses.replace(learning_preset("paper"), photometric_radius=2)
    assert load_config(None, AdaptConfig).schedule == learning_preset("cpu")
    path.write_text("preset: gpu\nlearning:\n  visual_lr: 1.0e-3\n")
    with pytest.raises(ConfigError, match="unknown learning preset 'gpu'"):
        load_config(path, AdaptConfig)


def test_overrides_win_over_the_file(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("name: n\ncount: 4\ninner: {size: [1, 2], ratio: 0.5}\n")
    obj = load_config(path, Outer, {"count": 9, "inner.ratio": 1.0, "tracking": {"updates": 2}})
    assert (obj.count, obj.inner, obj.tracking.updates) == (9, Inner((1, 2), 1.0), 2)
    assert load_config(None, Inner, {"ratio": 0.1}) == Inner(ratio=0.1)


def test_float_fields_take_ints_and_exponent_text() -> None:
    obj = config_from_dict({"name": "n", "scale": 2, "inner": {"ratio": "1e-1"}}, Outer)
    assert obj.scale == 2.0 and isinstance(obj.scale, float) and obj.inner.ratio == 0.1


# --------------------------------------------------------------------------- failures


def test_wrong_type_names_file_and_key_path() -> None:
    msg = _error({"name": "n", "tracking": {"patches_per_frame": "many"}})
    assert msg == "configs/run.yaml: tracking.patches_per_frame: expected int, got 'many'"


def test_unknown_key_suggests_the_closest() -> None:
    assert _error({"name": "n", "cuont": 1}) == (
        "configs/run.yaml: cuont: unknown key; did you mean 'count'?")
    assert "inner.raito: unknown key; did you mean 'ratio'?" in _error(
        {"name": "n", "inner": {"raito": 0.5}})
    assert "known keys: size, ratio" in _error({"name": "n", "inner": {"zzz": 1}})


@pytest.mark.parametrize(("data", "expected"), [
    ({"name": "n", "count": True}, "count: expected int, got True"),
    ({"name": "n", "count": 2.5}, "count: expected int, got 2.5"),
    ({"name": "n", "scale": True}, "scale: expected float, got True"),
    ({"name": "n", "scale": 10**400}, "scale: number too large"),
    ({"name": "n", "enabled": "yes please"}, "enabled: expected bool"),
    ({"name": 3}, "name: expected text, got 3"),
    ({"name": "n", "count": None}, "count: expected int, got None"),
    ({"name": "n", "limit": "x"}, "limit: expected int or null, got 'x'"),
    ({"name": "n", "mode": "slow"}, "mode: expected one of 'fast', 'exact', got 'slow'"),
    ({"name": "n", "inner": {"size": [1]}}, "inner.size: expected a list of 2 values"),
    ({"name": "n", "inner": {"size": [1, "b"]}}, "inner.size[1]: expected int, got 'b'"),
    ({"name": "n", "inner": 5}, "inner: expected a mapping of Inner keys, got 5"),
    ({"name": "n", "tags": "abc"}, "tags: expected a list of text"),
    ({"name": "n", "tags": ["a", 1]}, "tags[1]: expected text, got 1"),
    ({"name": "n", "weights": {"w": "heavy"}}, "weights.w: expected float"),
    ({"name": "n", "color": "green"}, "color: expected one of 'red', 'blue', got 'green'"),
    ({"name": "n", "folder": 7}, "folder: expected a path"),
    ({}, "name: missing (this key is required)"),
    ({"name": "n", 5: 1}, "keys must be text"),
])
def test_each_wrong_value_is_one_config_error(data: dict, expected: str) -> None:
    assert expected in _error(data)


def test_out_of_range_values_come_from_the_dataclass_checks() -> None:
    assert _error({"name": "n", "inner": {"ratio": 2.0}}) == (
        "configs/run.yaml: inner: ratio must lie in (0, 1], got 2.0")
    assert "tracking: window must hold at least 4 frames" in _error(
        {"name": "n", "tracking": {"window": 2}})
    assert "settings: n_updates must be >= 1, got 0" in _error(
        {"data": ["d"], "out": "o", "settings": {"n_updates": 0}}, PretrainConfig)
    assert "settings.perturbation: rot_deg must be >= 0" in _error(
        {"data": ["d"], "out": "o", "settings": {"perturbation": {"rot_deg": -1}}},
        PretrainConfig)
    assert "lr must be > 0, got nan" in _error(
        {"data": ["d"], "out": "o", "lr": float("nan")}, PretrainConfig)
    assert "knobs: contrast must be positive" in _error(
        {"out": "o", "knobs": {"contrast": 0.0}}, SyntheticConfig)


def test_file_problems_name_the_file(tmp_path: Path) -> None:
    def err(text: str | bytes) -> str:
        path = tmp_path / "bad.yaml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        with pytest.raises(ConfigError) as exc:
            load_config(path, Outer)
        return str(exc.value)

    assert "bad.yaml: not valid YAML: line 2" in err("name: n\n  count: [1\n")
    assert "bad.yaml: expected a mapping of keys at the top, got a list" in err("- 1\n- 2\n")
    assert "bad.yaml: not UTF-8 text" in err(b"name: \xff\xfe\n")
    assert "bad.yaml: not valid YAML" in err("name: 2020-13-45\n")
    with pytest.raises(ConfigError, match="nope.yaml: cannot read"):
        load_config(tmp_path / "nope.yaml", Outer)


def test_a_bad_override_is_blamed_on_the_command_line(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("name: n\ncount: zero\n")
    with pytest.raises(ConfigError, match=r"c.yaml: count: expected int, got 'zero'"):
        load_config(path, Outer)
    path.write_text("name: n\n")
    with pytest.raises(ConfigError, match=r"^command line: count: expected int, got 'x'$"):
        load_config(path, Outer, {"count": "x"})


# --------------------------------------------------------------------------- paths


def test_paths_are_written_relative_to_the_repository() -> None:
    root = repo_root()
    assert root == REPO
    assert portable_path(REPO / "data" / "synth_train") == "data/synth_train"
    assert portable_path("runs/x.safetensors") == "runs/x.safetensors"
    assert portable_path("/elsewhere/synth_eval") == "/elsewhere/synth_eval"
    assert portable_path("/elsewhere/synth_eval", outside="name") == "synth_eval"
    cfg = PretrainConfig(data=(str(REPO / "data" / "a"), "/mnt/b"), out=str(REPO / "runs" / "r"))
    d = config_to_dict(cfg, outside="name")
    assert d["data"] == ["data/a", "b"] and d["out"] == "runs/r"


def test_shipped_weights_metadata_is_json_without_machine_paths() -> None:
    from avio.learning.checkpoint import default_weights_path, read_metadata

    text = (REPO / "avio" / "weights" / "frontend_cpu.json").read_text()
    meta = read_metadata(default_weights_path())
    assert json.loads(text) == meta
    for bad in MACHINE_PATHS:
        assert bad not in text and bad not in json.dumps(meta)
    configs = [ph["train_config"] for ph in meta["phases"] if "train_config" in ph]
    assert len(configs) == 8
    for tc in configs:
        assert isinstance(tc, dict)
        cfg = config_from_dict(tc, PretrainConfig, "frontend_cpu.json")
        assert all(not Path(d).is_absolute() for d in cfg.data)


# --------------------------------------------------------------------------- configs/


def _first_line(path: Path) -> str:
    return path.read_text().splitlines()[0]


@pytest.mark.parametrize("path", sorted((REPO / "configs").rglob("*.yaml")),
                         ids=lambda p: str(p.relative_to(REPO / "configs")))
def test_every_shipped_config_loads_and_says_what_it_reproduces(path: Path) -> None:
    assert _first_line(path).startswith("# Reproduces ")
    rel = path.relative_to(REPO / "configs")
    text = path.read_text()
    for bad in MACHINE_PATHS:
        assert bad not in text
    if rel.parts[0] == "pretrain":
        cfg = load_config(path, PretrainConfig)
        assert cfg.phase_name and cfg.phase_name.startswith(rel.stem)
        assert all(not Path(d).is_absolute() for d in cfg.data)
    elif rel.name.startswith("frontend_"):
        load_config(path, FrontendEvalConfig)
    elif rel.parts[0] == "synthetic":
        load_config(path, SyntheticConfig)
    elif rel.parts[0] == "run":
        from avio.vio.visual_inertial import VioConfig

        load_config(path, VioConfig)
    elif rel.name.startswith("odometry_"):
        from avio.commands.eval_odometry import OdometryEvalConfig

        cfg = load_config(path, OdometryEvalConfig)
        assert all(not Path(d).is_absolute() for d in cfg.data)
    else:
        pytest.fail(f"no test knows {rel}")


def test_the_every_frame_run_config_is_the_default_without_skipping() -> None:
    from avio.vio.visual_inertial import VioConfig

    default = load_config(REPO / "configs" / "run" / "default.yaml", VioConfig)
    assert default == VioConfig()
    every = load_config(REPO / "configs" / "run" / "every_frame.yaml", VioConfig)
    assert every == dataclasses.replace(default, skip_flow_frac=0.0)


def test_pretrain_phase_configs_match_the_shipped_lineage() -> None:
    """Each phase's file is the config recorded in the weights, but for where runs chain."""
    from avio.learning.checkpoint import default_weights_path, read_metadata

    meta = read_metadata(default_weights_path())
    chained = {"init_weights", "export", "phase_name", "threads"}
    for ph in meta["phases"]:
        if "train_config" not in ph:
            continue
        n = ph["name"].split()[0]
        cfg = config_to_dict(load_config(REPO / "configs" / "pretrain" / f"{n}.yaml",
                                         PretrainConfig))
        rec = ph["train_config"]
        for key, value in rec.items():
            if key not in chained and key != "settings":
                assert cfg[key] == value, (n, key)
        for key, value in rec["settings"].items():
            assert cfg["settings"][key] == value, (n, key)
        assert cfg["phase_name"] == ph["name"]
    assert math.isinf(load_config(REPO / "configs/pretrain/phase1.yaml",
                                  PretrainConfig).settings.loss_clamp_rad)


def test_scripts_take_a_config_and_flags_override_it() -> None:
    from avio.cli import parse_given
    from avio.commands import eval_frontend, make_synthetic, pretrain

    cfg = pretrain.parse_args(["--config", str(REPO / "configs/pretrain/phase9.yaml"),
                               "--steps", "10", "--rot-deg", "1.0", "--no-crop"])
    assert cfg.steps == 10 and cfg.settings.perturbation.rot_deg == 1.0 and cfg.crop is None
    assert cfg.lr == 3e-5 and cfg.seed == 9 and len(cfg.data) == 5 and cfg.threads == 2
    plain = pretrain.parse_args(["--data", "d", "--out", "o", "--updates", "4", "--ba", "off"])
    assert plain.settings.n_updates == 4 and not plain.settings.use_ba and plain.threads == 1
    p = eval_frontend.build_parser()
    a, given = parse_given(p, ["--config",
                                             str(REPO / "configs/eval/frontend_synth_eval.yaml"),
                                             "--frontend", "both", "--patches", "12"])
    ev = eval_frontend.config_from_args(p, a, given)
    assert ev.frontend == ("learned", "klt") and ev.protocol.patches == 12
    assert ev.protocol.perturbation == Perturbation(1.5, 0.08, 0.3)
    syn, _ = make_synthetic.parse_args(["--config",
                                        str(REPO / "configs/synthetic/default_sequence.yaml"),
                                        "--out", "o", "--seconds", "1", "--width", "64"])
    assert (syn.out, syn.seconds, syn.knobs.width, syn.knobs.height) == ("o", 1.0, 64, 480)
    from avio.commands import eval_odometry

    p = eval_odometry.build_parser()
    a, given = parse_given(p, [
        "--config", str(REPO / "configs/eval/odometry_learned.yaml"), "--seeds", "3",
        "--patches", "32", "--mode", "vio"])
    od = eval_odometry.config_from_args(p, a, given)
    assert od.seeds == (3,) and od.tracking.patches_per_frame == 32 and od.mode == "vio"
    assert len(od.data) == 9 and od.frontend == ("learned",) and od.threads == 2
    a, given = parse_given(p, ["--data", "d", "--edge-frame-radius", "3"])
    plain = eval_odometry.config_from_args(p, a, given)
    assert plain.frontend == ("learned", "klt") and plain.tracking.edge_frame_radius == 3
    assert plain.tracking == dataclasses.replace(VoConfig(), edge_frame_radius=3)
    with pytest.raises(ConfigError, match="^command line: steps must be >= 1, got 0$"):
        pretrain.parse_args(["--data", "d", "--out", "o", "--steps", "0"])


# --------------------------------------------------------------------------- fuzz

_FIELDS = ["data", "out", "preset", "steps", "lr", "crop", "scale", "settings", "n_updates",
           "perturbation", "rot_deg", "protocol", "frontend", "knobs", "contrast", "seed"]
_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True)
    | st.text(max_size=8) | st.sampled_from(["cpu", "learned", "klt", "1e-3", "paper"]),
    lambda kids: st.lists(kids, max_size=4)
    | st.dictionaries(st.sampled_from(_FIELDS) | st.text(max_size=6), kids, max_size=5),
    max_leaves=20)
_configs = st.dictionaries(st.sampled_from(_FIELDS) | st.text(max_size=6), _values, max_size=8)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=_configs, cls=st.sampled_from([PretrainConfig, FrontendEvalConfig, SyntheticConfig,
                                           Outer, VoConfig]))
def test_fuzz_random_mappings_only_ever_raise_config_error(data: dict, cls: type) -> None:
    try:
        obj = config_from_dict(data, cls, "fuzz.yaml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.yaml: ")
    else:
        assert isinstance(obj, cls)
        assert config_from_dict(config_to_dict(obj), cls) == obj or _has_nan(obj)


def _has_nan(obj: object) -> bool:
    return "nan" in json.dumps(config_to_dict(obj)).lower()


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(blob=st.binary(max_size=200) | st.text(max_size=200).map(str.encode)
       | st.sampled_from([b"steps: [", b"&a [*a]", b"? [1]\n: 2", b"data: !!python/none x",
                          b"out: 2020-13-45", b"!!binary x", b"data: [a]\nout: o\nlr: .nan"]))
def test_fuzz_random_bytes_only_ever_raise_config_error(blob: bytes, tmp_path: Path) -> None:
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(blob)
    try:
        load_config(path, PretrainConfig)
    except ConfigError as exc:
        assert "fuzz.yaml" in str(exc)
