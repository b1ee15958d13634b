"""Navigator spec strings -> navigators. The grammar (what ``navsim --navigator`` and ``navsim navigator
serve`` accept)::

    oracle                  geodesic oracle (needs privileged state; cannot be served)
    teacher                 the reference VLA's demonstration teacher (privileged, as the oracle)
    forward[:CM]            always ``move forward CM cm`` (25 by default)
    random[:SEED]           uniform over NaVILA's actions, seeded (0 by default)
    hf:PATH[?K=V&...]       a local Hugging Face image-text-to-text checkpoint
    reference[?K=V&...]     the reference VLA shipped in vla_bridge/reference/checkpoint
    shaped:NAME[?K=V&...]   a random-weight LLaVA of a named shape (llava-8b: NaVILA's), built in memory,
                            answering NaVILA's moves and turns: for throughput studies (vla_bridge.shaped)
    http://HOST:PORT        our HTTP navigator server (https:// too)
    navila-tcp://HOST:PORT  a NaVILA-Bench VLM server (or ours speaking its protocol)
    py:MODULE:FACTORY[?K=V&...]  a plugin: ``FACTORY(**options)`` from an importable module
    plugin:NAME[?K=V&...]   a plugin installed as entry point NAME in the group ``legnav.navigators``

Keyword options go to the navigator's constructor (``device``, ``dtype``, ``token``, ``read_timeout_s``,
...); the ``?K=V`` options of a plugin, ``hf:`` or ``reference`` spec too, each converted by the
constructor's annotation of K (int, float, bool as true/false, str; by its text where K has none). A
plugin factory must return a `Navigator`; one that also has ``model`` (a torch.nn.Module) and
``encode(observation)`` (the model's inputs) can be compressed. Heavy modules (torch, transformers,
httpx) are imported only by the specs that need them.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import json
import os
import types
import typing
from collections.abc import Callable
from pathlib import Path
from urllib.parse import parse_qsl, urlsplit

from vla_bridge.errors import NavigatorSpecError
from vla_bridge.navigator import Navigator

#: the bearer token an ``http://`` navigator sends when no ``token`` option is given
TOKEN_ENV = "LEGNAV_NAVIGATOR_TOKEN"
#: the entry-point group installed packages register navigator factories in
PLUGIN_GROUP = "legnav.navigators"
PLUGIN_KINDS = ("py", "plugin")
SPEC_FORMS = (
    "oracle",
    "teacher",
    "forward[:CM]",
    "random[:SEED]",
    "hf:PATH[?K=V&...]",
    "reference[?K=V&...]",
    "shaped:NAME[?K=V&...]",
    "http://HOST:PORT",
    "navila-tcp://HOST:PORT",
    "py:MODULE:FACTORY[?K=V&...]",
    "plugin:NAME[?K=V&...]",
)

#: the kinds that are a torch model this process builds: they take a ``device`` and can be compressed
MODEL_KINDS = ("hf", "reference", "shaped")
SHAPED = "shaped"
#: the kinds written alone (`oracle`, not `oracle:1`)
NO_ARGUMENT_KINDS = ("oracle", "teacher", "reference")


def _int(spec: str, part: str, what: str) -> int:
    try:
        return int(part)
    except ValueError:
        raise NavigatorSpecError(f"{spec!r}: {what} {part!r} is not an integer") from None


def _host_port(spec: str) -> tuple[str, int]:
    try:
        parts = urlsplit(spec)
        host, port = parts.hostname, parts.port
    except ValueError as exc:  # urlsplit's own message names the bad port
        raise NavigatorSpecError(f"{spec!r}: {exc}") from None
    if not host:
        raise NavigatorSpecError(f"{spec!r}: missing HOST in {parts.scheme}://HOST:PORT")
    if port is None:
        raise NavigatorSpecError(f"{spec!r}: missing PORT in {parts.scheme}://HOST:PORT")
    if parts.path not in ("", "/"):
        raise NavigatorSpecError(f"{spec!r}: unexpected path {parts.path!r} after HOST:PORT")
    return host, port


def _bind(spec: str, kind: str, factory: Callable, *args, **options) -> None:
    """NavigatorSpecError naming the options unless ``factory(*args, **options)`` fits its signature."""
    try:
        inspect.signature(factory).bind(*args, **options)
    except TypeError as exc:
        raise NavigatorSpecError(f"{spec!r}: bad options {sorted(options)} for {kind}: {exc}") from None


def _build(spec: str, kind: str, factory: Callable, *args, **options):
    """``factory(*args, **options)``, options checked against its signature first so that a typo names
    itself (and a TypeError from inside the navigator is not mistaken for one)."""
    _bind(spec, kind, factory, *args, **options)
    return factory(*args, **options)


def reference_checkpoint() -> Path:
    """The reference VLA's checkpoint folder; NavigatorSpecError when it has not been built/shipped."""
    from vla_bridge.reference import checkpoint_path

    path = checkpoint_path()
    if not (path / "config.json").is_file():
        raise NavigatorSpecError(f"'reference': no reference checkpoint at {path} (config.json missing)")
    return path


def _option_value(text: str) -> int | float | bool | str:
    """An option's value typed by its text, for a parameter without an annotation."""
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


#: the types an option's text converts to, in the order tried when an annotation allows several
_OPTION_TYPES = (bool, int, float)
_NO_HINT = object()


def _hints(factory: Callable) -> dict[str, object]:
    """The factory's parameter annotations, resolved; none where they cannot be (a missing import)."""
    target = factory.__init__ if inspect.isclass(factory) else factory
    try:
        return typing.get_type_hints(target)
    except Exception:  # noqa: BLE001 - any error evaluating a plugin's annotations: typed by the text
        return {}


def _convert(spec: str, name: str, text: str, hint: object) -> object:
    """`text` as the annotation `hint` asks: text where it takes str (or a type text cannot be), else the
    first of bool (true/false), int, float it takes and the text reads as; NavigatorSpecError naming the
    option otherwise."""
    if hint is _NO_HINT:
        return _option_value(text)
    union = typing.get_origin(hint) in (typing.Union, types.UnionType)
    accepted = typing.get_args(hint) if union else (hint,)
    wanted = [t for t in _OPTION_TYPES if t in accepted]
    if str in accepted or not wanted:
        return text
    for kind in wanted:
        if kind is bool and text in ("true", "false"):
            return text == "true"
        if kind is not bool:
            try:
                return kind(text)
            except ValueError:
                pass
    names = " or ".join("true/false" if t is bool else t.__name__ for t in wanted)
    raise NavigatorSpecError(f"{spec!r}: option {name}={text!r} is not {names}")


def spec_options(spec: str, query: str, factory: Callable) -> dict[str, object]:
    """The ``K=V&...`` after a spec's ``?``, each value converted by the factory's annotation of K (int,
    float, bool, str), by its text where K has none."""
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError:
        raise NavigatorSpecError(f"{spec!r}: options after '?' must be K=V joined by '&'") from None
    hints = _hints(factory)
    return {key: _convert(spec, key, value, hints.get(key, _NO_HINT)) for key, value in pairs}


def _py_factory(spec: str, target: str) -> Callable:
    module_name, colon, attr = target.partition(":")
    if not module_name or not colon or not attr:
        raise NavigatorSpecError(f"{spec!r}: expected py:MODULE:FACTORY, e.g. py:my_lab.navigators:build")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise NavigatorSpecError(f"{spec!r}: cannot import module {module_name!r} ({exc})") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise NavigatorSpecError(f"{spec!r}: module {module_name!r} has no callable {attr!r}")
    return factory


def _entry_point_factory(spec: str, name: str) -> Callable:
    found = importlib.metadata.entry_points(group=PLUGIN_GROUP, name=name)
    if not found:
        installed = sorted(ep.name for ep in importlib.metadata.entry_points(group=PLUGIN_GROUP))
        raise NavigatorSpecError(
            f"{spec!r}: no entry point {name!r} in group {PLUGIN_GROUP!r}; installed: "
            f"{', '.join(installed) or 'none'}"
        )
    entry_point = next(iter(found))
    try:
        return entry_point.load()
    except (ImportError, AttributeError) as exc:
        raise NavigatorSpecError(
            f"{spec!r}: entry point {entry_point.value!r} does not load ({exc})"
        ) from None


def _plugin_factory(spec: str, kind: str, target: str) -> Callable:
    return _py_factory(spec, target) if kind == "py" else _entry_point_factory(spec, target)


def _plugin(spec: str, kind: str, arg: str, options: dict) -> Navigator:
    """A plugin navigator: its factory, called with the spec's options and the caller's, type-checked."""
    target, _, query = arg.partition("?")
    factory = _plugin_factory(spec, kind, target)
    navigator = _build(spec, "this plugin", factory, **{**spec_options(spec, query, factory), **options})
    if not isinstance(navigator, Navigator):
        raise NavigatorSpecError(
            f"{spec!r}: the factory returned a {type(navigator).__name__}, "
            "not a vla_bridge.navigator.Navigator"
        )
    return navigator


#: where an HF checkpoint keeps its image processor's settings: a file of its own, or the processor's
PROCESSOR_FILES = ("preprocessor_config.json", "processor_config.json")
#: keys of an image processor that resizes within a pixel budget, keeping a frame's own resolution
PIXEL_BUDGET_KEYS = ("min_pixels", "max_pixels", "merge_size")
#: what a plugin factory may carry to state the frames its model was made for
PREFERRED_SIZE_ATTR = "preferred_frame_size_px"


def _side_px(size: object) -> int | None:
    if isinstance(size, int):
        return size
    if isinstance(size, dict):
        if isinstance(size.get("height"), int) and isinstance(size.get("width"), int):
            return max(size["height"], size["width"])
        for key in ("shortest_edge", "longest_edge"):
            if isinstance(size.get(key), int):
                return size[key]
    return None


def processor_image_size_px(image_processor: dict) -> int | None:
    """The side of the square an image processor turns one frame into: its crop where it crops, its tile
    where it tiles (Idefics3, SmolVLM: the HF adapter takes one tile per frame), else its resize target;
    None for a processor that keeps a frame's resolution within a pixel budget (Qwen2-VL)."""
    if any(key in image_processor for key in PIXEL_BUDGET_KEYS):
        return None
    crop = ("crop_size",) if image_processor.get("do_center_crop") else ()
    for key in (*crop, "max_image_size", "size"):
        side = _side_px(image_processor.get(key))
        if side is not None:
            return side
    return None


def _image_processor_settings(path: Path) -> dict | None:
    """The image processor's saved settings in a checkpoint folder, without loading the processor."""
    for name in PROCESSOR_FILES:
        file = path / name
        if not file.is_file():
            continue
        try:
            saved = json.loads(file.read_text())
        except (OSError, ValueError) as exc:
            raise NavigatorSpecError(f"{file}: cannot be read as JSON ({exc})") from None
        settings = saved.get("image_processor", saved) if isinstance(saved, dict) else None
        if isinstance(settings, dict) and ("size" in settings or "crop_size" in settings):
            return settings
    return None


def _checkpoint_frame_size_px(path: Path) -> int | None:
    """An HF checkpoint's processor image size, else its vision tower's ``image_size`` (config only)."""
    settings = _image_processor_settings(path)
    if settings is not None:
        return processor_image_size_px(settings)
    from huggingface_hub.errors import StrictDataclassError
    from transformers import AutoConfig

    try:
        config = AutoConfig.from_pretrained(path, local_files_only=True)
    except (OSError, ValueError):  # loading it fails the same way, with the run's checks naming it
        return None
    except (TypeError, StrictDataclassError) as exc:  # a field of the wrong type; the message names it
        raise NavigatorSpecError(f"{path / 'config.json'}: {' '.join(str(exc).split())}") from None
    size = getattr(getattr(config, "vision_config", None), "image_size", None)
    return size if isinstance(size, int) else None


def preferred_frame_size_px(spec: str) -> int | None:
    """The square frame size a navigator's model was made for, read without building the navigator: the
    frames the reference VLA was trained on, an ``hf:`` checkpoint's processor image size, a plugin
    factory's ``preferred_frame_size_px`` attribute. None where a spec states none (baselines, remote
    navigators, pixel-budget processors such as Qwen2-VL's) or does not resolve (the run's start checks
    name what is wrong with it); NavigatorSpecError for a checkpoint config with a field of the wrong type."""
    kind, _, arg = spec.strip().partition("?")[0].partition(":")
    if kind == "reference" and not arg:
        from vla_bridge.reference import TRAINING_FRAME_SIZE_PX

        return TRAINING_FRAME_SIZE_PX
    path = hf_path(spec)
    if path is not None:
        return _checkpoint_frame_size_px(path) if (path / "config.json").is_file() else None
    if kind == SHAPED:
        from vla_bridge.shaped import SHAPES

        return SHAPES[arg].size.image_size_px if arg in SHAPES else None
    if kind in PLUGIN_KINDS and arg:
        target = arg.partition("?")[0]
        try:
            factory = _plugin_factory(spec, kind, target)
        except NavigatorSpecError:
            return None
        size = getattr(factory, PREFERRED_SIZE_ATTR, None)
        return size if isinstance(size, int) else None
    return None


def hf_path(spec: str) -> Path | None:
    """The folder an ``hf:PATH[?K=V&...]`` spec names (not checked), None for other kinds."""
    kind, _, arg = spec.strip().partition("?")[0].partition(":")
    return Path(arg).expanduser() if kind == "hf" and arg else None


def hf_checkpoint(spec: str) -> Path:
    """The folder an ``hf:PATH`` spec names, checked without loading anything: NavigatorSpecError unless
    it is a folder with the config.json every Hugging Face checkpoint has."""
    path = hf_path(spec)
    if path is None:
        raise NavigatorSpecError(f"{spec!r}: missing PATH in hf:PATH")
    if not path.is_dir():
        raise NavigatorSpecError(f"{spec!r}: {path} is not a directory")
    if not (path / "config.json").is_file():
        raise NavigatorSpecError(f"{spec!r}: {path} has no config.json (not a Hugging Face checkpoint)")
    return path


def spec_kind(spec: str) -> str:
    """A spec's kind: `hf` of `hf:PATH?K=V`, `reference` of `reference?K=V`."""
    return spec.strip().partition("?")[0].partition(":")[0]


def model_spec(spec: str) -> tuple[Path, dict[str, object]] | None:
    """For ``hf:PATH[?K=V&...]`` and ``reference[?K=V&...]``: the checkpoint folder (checked) and the
    options, typed by `HFNavigator`'s signature; None for the other kinds."""
    head, _, query = spec.strip().partition("?")
    kind, _, arg = head.partition(":")
    if kind == "hf":
        path = hf_checkpoint(head)
    elif kind == "reference" and not arg:
        path = reference_checkpoint()
    else:
        return None
    from vla_bridge.hf import HFNavigator

    return path, spec_options(spec, query, HFNavigator)


def _shaped(spec: str) -> tuple[str, dict[str, object]] | None:
    """For ``shaped:NAME[?K=V&...]``: the shape's name (checked) and the options, typed by
    `shaped_navigator`'s signature; None for the other kinds."""
    head, _, query = spec.strip().partition("?")
    kind, _, name = head.partition(":")
    if kind != SHAPED:
        return None
    from vla_bridge.shaped import shape_of, shaped_navigator

    shape_of(name)
    return name, spec_options(spec, query, shaped_navigator)


def model_skeleton_of(spec: str) -> tuple[object, object] | None:
    """A model spec's model on the meta device (its module tree and sizes) and its ``dtype`` option,
    without loading or making any weights; None for the kinds that are no model."""
    shaped = _shaped(spec)
    if shaped is not None:
        from vla_bridge.shaped import shaped_skeleton

        name, options = shaped
        return shaped_skeleton(name), options.get("dtype")
    target = model_spec(spec)
    if target is None:
        return None
    from vla_bridge.hf import model_skeleton

    path, options = target
    return model_skeleton(path), options.get("dtype")


def check_model_spec(spec: str):
    """What building a model navigator (``hf:``, ``reference``, ``shaped:``) would refuse, found without
    loading its weights (options, processor, model class); its module tree on the meta device, None for
    other kinds."""
    shaped = _shaped(spec)
    if shaped is not None:
        from vla_bridge.shaped import check_shaped, shaped_navigator

        name, options = shaped
        _bind(spec, SHAPED, shaped_navigator, name, **options)
        try:
            return check_shaped(name, **options)
        except ValueError as exc:  # an option
            raise NavigatorSpecError(f"{spec!r}: {exc}") from None
    target = model_spec(spec)
    if target is None:
        return None
    from vla_bridge.errors import NavigatorError
    from vla_bridge.hf import HFNavigator, check_checkpoint

    path, options = target
    _bind(spec, spec_kind(spec), HFNavigator, path, **options)
    try:
        return check_checkpoint(path, **options)
    except NavigatorError as exc:  # names the checkpoint
        raise NavigatorSpecError(str(exc)) from None
    except ValueError as exc:  # an option
        raise NavigatorSpecError(f"{spec!r}: {exc}") from None


def make_navigator(spec: str, **options) -> Navigator:
    """The navigator a spec string names (grammar in the module docstring)."""
    if not isinstance(spec, str) or not spec.strip():
        raise NavigatorSpecError(f"empty navigator spec; expected one of {', '.join(SPEC_FORMS)}")
    spec = spec.strip()
    model = model_spec(spec)
    if model is not None:
        from vla_bridge.hf import HFNavigator

        path, spec_opts = model
        return _build(spec, spec_kind(spec), HFNavigator, path, **{**spec_opts, **options})
    shaped = _shaped(spec)
    if shaped is not None:
        from vla_bridge.shaped import shaped_navigator

        name, spec_opts = shaped
        return _build(spec, SHAPED, shaped_navigator, name, **{**spec_opts, **options})
    kind, _, arg = spec.partition(":")
    if kind == "oracle" and not arg:
        from vla_bridge.oracle import OracleConfig, OracleNavigator

        return OracleNavigator(_build(spec, kind, OracleConfig, **options))
    if kind == "teacher" and not arg:
        from vla_bridge.teacher import PursuitTeacher, TeacherConfig

        return PursuitTeacher(_build(spec, kind, TeacherConfig, **options))
    if kind == "forward":
        from vla_bridge.baselines import ForwardOnlyNavigator

        if arg:
            options["amount_cm"] = _int(spec, arg, "forward step (cm)")
        return _build(spec, kind, ForwardOnlyNavigator, **options)
    if kind == "random":
        from vla_bridge.baselines import RandomNavigator

        seed = _int(spec, arg, "seed") if arg else 0
        return _build(spec, kind, RandomNavigator, seed, **options)
    if kind in ("http", "https"):
        from vla_bridge.remote.http_client import HTTPNavigator

        _host_port(spec)
        options.setdefault("token", os.environ.get(TOKEN_ENV))
        return _build(spec, kind, HTTPNavigator, spec, **options)
    if kind in PLUGIN_KINDS:
        if not arg:
            raise NavigatorSpecError(f"{spec!r}: expected py:MODULE:FACTORY or plugin:NAME")
        return _plugin(spec, kind, arg, options)
    if kind == "navila-tcp":
        from vla_bridge.remote.navila_tcp import NavilaTCPNavigator

        host, port = _host_port(spec)
        return _build(spec, kind, NavilaTCPNavigator, host, port, **options)
    if kind in NO_ARGUMENT_KINDS:
        raise NavigatorSpecError(f"{spec!r}: {kind} takes no argument; write {kind!r}")
    raise NavigatorSpecError(f"{spec!r}: unknown navigator {kind!r}; expected one of {', '.join(SPEC_FORMS)}")
