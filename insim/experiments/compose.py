"""A study's configuration composed in plain Python, as the ``insim`` command composes it.

:func:`compose` builds the configuration that ``insim key=value ...`` runs, without Hydra:
the schema's defaults (:class:`insim.experiments.config.Config`), then each group's option
(:data:`DEFAULTS`, or the one chosen) from :data:`GROUPS`, then the experiment
(``conf/experiment/<name>.yaml``, insim's or your own in ``config_dir``: its ``override
/<group>: <option>`` choices and its keys), then the keys given. :func:`study` validates the
result into a :class:`~insim.experiments.study.StudySpec` with the command's own messages.

The groups' options are library objects (the IMU grades of :mod:`insim.base.sensors`, the
GNSS presets of :mod:`insim.simulation.gnss`, the paper's models of
:mod:`insim.navigation.error_state`, the cameras of :mod:`insim.simulation.camera`);
``conf/<group>/*.yaml``, which Hydra reads for the command, hold the same values, and a
test compares the two. The experiments are read from
their YAML files by both.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ..base.sensors import IMU_GRADES
from ..navigation.error_state import PAPER_MODELS
from ..simulation.camera import PRESETS as CAMERA_PRESETS
from ..simulation.gnss import GNSS_PRESETS
from .config_groups import ConfigError, camera_preset, fail

CONF = Path(__file__).resolve().parents[1] / "conf"
"""insim's configuration directory (the Hydra config module ``insim.conf``)."""
GROUPS: dict[str, dict[str, dict]] = {
    "trajectory": {"survey_strips": {}, "file": {"kind": "file", "path": "???"}},
    "imu": {name: {k: dict(v) for k, v in grade.items() if v} for name, grade in IMU_GRADES.items()},
    "gnss": copy.deepcopy(GNSS_PRESETS),
    "model": {"table1": {name: [list(b) for b in blocks] for name, blocks in PAPER_MODELS.items()}},
    "camera": {"none": {}, **{name: camera_preset(spec) for name, spec in CAMERA_PRESETS.items()}},
}
"""The options of each configuration group: what each sets, at the group's key."""
DEFAULTS = {"trajectory": "survey_strips", "imu": "tactical", "gnss": "ppk", "model": "table1",
            "camera": "none"}
"""The option of each group that ``conf/config.yaml`` chooses."""
DEFAULT_EXPERIMENT = "paper"


def leaves(prefix: str, value: Any) -> dict[str, Any]:
    """The dotted keys a value sets at ``prefix`` (a mapping's leaves; anything else is one)."""
    if isinstance(value, Mapping) and value:
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(leaves(f"{prefix}.{k}" if prefix else str(k), v))
        return out
    return {prefix: value} if prefix else {}


def _set(tree: dict, dotted: str, value: Any) -> None:
    node = tree
    *parents, last = dotted.split(".")
    for p in parents:
        child = node.get(p)
        if not isinstance(child, dict):
            child = node[p] = {}
        node = child
    node[last] = copy.deepcopy(value)


def _merge(tree: dict, values: Mapping) -> None:
    for key, value in leaves("", values).items():
        _set(tree, key, value)
    for key, value in values.items():  # an empty mapping given still sets the key
        if isinstance(value, Mapping) and not value:
            _set(tree, key, {})


def _dirs(config_dir) -> list[Path]:
    if config_dir is None:
        return []
    dirs = config_dir if isinstance(config_dir, list | tuple) else [config_dir]
    for d in dirs:
        if not isinstance(d, str | os.PathLike):
            raise TypeError(f"`config_dir` must be a directory or a list of them, got {config_dir!r}")
    return [Path(d) for d in dirs]


def experiment_file(name: str, config_dir=None) -> Path:
    """The file of experiment ``name``: insim's own, else ``<dir>/experiment/<name>.yaml`` of
    the first of ``config_dir`` (a directory or a list of them) that has it (Hydra searches
    insim's first too)."""
    if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
        fail("experiment", f"must be the name of an experiment file, got {name!r}")
    for d in [CONF, *_dirs(config_dir)]:
        path = d / "experiment" / f"{name}.yaml"
        if path.is_file():
            return path
    known = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
    where = "".join(f", or a file {d / 'experiment' / name}.yaml" for d in _dirs(config_dir))
    fail("experiment", f"no experiment {name!r}; insim's are {', '.join(known)}{where}")


def own(path: Path) -> bool:
    """Whether an experiment file is your own (not one of insim's)."""
    return path.parent.parent.resolve() != CONF.resolve()


def read_experiment(path: Path) -> tuple[list[str], dict[str, str], dict]:
    """``(bases, choices, body)`` of an experiment file: the experiments its defaults list
    extends (``- replay``), the group options it overrides (``- override /imu: ideal``) and
    the keys it sets. Errors name the file (and the line of a YAML error)."""
    try:
        text = path.read_text()
        tree = OmegaConf.to_container(OmegaConf.create(text), resolve=False) if text.strip() else {}
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{where}: not valid YAML ({getattr(e, 'problem', None) or e})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot be read ({e})") from None
    except OmegaConfBaseException as e:
        raise ConfigError(f"{path}: {' '.join(str(e).split())[:300]}") from None
    if not text.lstrip().startswith("# @package _global_"):
        raise ConfigError(f"{path}: an experiment file must start with the line `# @package _global_` "
                          "(its keys are the study's top-level keys)")
    tree = {} if tree is None else tree
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: must be a mapping of keys, got {type(tree).__name__}")
    bases: list[str] = []
    choices: dict[str, str] = {}
    for entry in tree.pop("defaults", None) or []:
        if entry == "_self_":
            continue
        if isinstance(entry, str):
            bases.append(entry)
            continue
        ok = isinstance(entry, dict) and len(entry) == 1
        group, option = next(iter(entry.items())) if ok else (None, None)
        group = str(group).removeprefix("override ").lstrip("/") if ok else None
        if group not in GROUPS or not isinstance(option, str):
            raise ConfigError(f"{path}: `defaults`: entries must be another experiment (`- replay`) or "
                              f"`- override /<group>: <option>` with a group of {', '.join(GROUPS)}, "
                              f"got {entry!r}")
        choices[group] = option
    return bases, choices, tree


def experiment_layers(name: str, config_dir=None, _seen: tuple = ()) -> list[tuple[Path, dict, dict]]:
    """The experiment ``name`` as ``(file, choices, body)`` layers, the experiments it extends
    first (:func:`read_experiment`), in the order they are merged."""
    if name in _seen:
        fail("experiment", f"{name!r} extends itself (through {' -> '.join(_seen)})")
    path = experiment_file(name, config_dir)
    bases, choices, body = read_experiment(path)
    layers = []
    for base in bases:
        layers += experiment_layers(base, config_dir, (*_seen, name))
    return layers + [(path, choices, body)]


def compose(keys: Mapping[str, Any] | None = None, experiment: str | None = None,
            config_dir=None) -> tuple[dict, list[str]]:
    """The configuration of ``insim [experiment=...] key=value ...`` as plain data, and the keys
    given (the dotted keys of ``keys``, those a group option chosen in ``keys`` sets and those
    your own experiment files set, as :func:`insim.experiments.config.validate` takes them).

    ``keys``: the command's keys as Python values, nested mappings or dotted names
    (``{"trajectory": {"duration_s": 1200}}`` or ``{"trajectory.duration_s": 1200}``); a
    string at a group's key chooses its option (``{"imu": "navigation"}``). ``config_dir``:
    the directory (or directories) of your own experiment files, ``<dir>/experiment/``.
    """
    keys = dict(keys or {})
    name = experiment or DEFAULT_EXPERIMENT
    layers = experiment_layers(name, config_dir)
    choices = dict(DEFAULTS)
    for _, layer_choices, _ in layers:
        choices.update(layer_choices)
    values: dict[str, Any] = {}
    given_choices = []
    for key, value in keys.items():
        if key in GROUPS and isinstance(value, str):
            choices[key] = value
            given_choices.append(key)
        elif key in GROUPS and not isinstance(value, Mapping):
            fail(key, f"must be the name of an option of the group {key} ({', '.join(GROUPS[key])}) or a "
                      f"mapping of its keys, got {value!r}")
        else:
            values[key] = value
    tree: dict = {}
    for group, option in choices.items():
        if option not in GROUPS[group]:
            fail(group, f"no option {option!r}; one of {', '.join(GROUPS[group])}")
        _merge(tree, {group: GROUPS[group][option]} if GROUPS[group][option] else {})
    _merge(tree, {"name": name})
    for _, _, body in layers:
        _merge(tree, body)
    for key, value in values.items():
        _merge(tree, {key: value})
    given = list(leaves("", values))
    for group in given_choices:
        given += list(leaves(group, GROUPS[group][choices[group]]))
    given += experiment_keys(layers)
    return tree, list(dict.fromkeys(given))


def experiment_keys(layers) -> list[str]:
    """The keys your own experiment files among ``layers`` set (:func:`experiment_layers`):
    their bodies and the group options they choose (insim's own experiments give none)."""
    keys: list[str] = []
    for path, choices, body in layers:
        if own(path):
            keys += list(leaves("", {k: v for k, v in body.items() if k != "hydra"}))
            for group, option in choices.items():
                keys += list(leaves(group, GROUPS[group].get(option, {})))
    return keys


def study(experiment: str | None = None, config_dir: str | Path | None = None,
          keys: Mapping[str, Any] | None = None, **kw: Any):
    """A validated :class:`~insim.experiments.study.StudySpec` from the ``insim`` command's
    keys as Python values, on the command's defaults (:func:`compose`): for example
    ``study(seeds=4, trajectory={"duration_s": 1200}, models=["m6", "m12"])`` or
    ``study(experiment="consistency")``. ``keys`` takes dotted names that are not Python
    identifiers (``keys={"gnss.rate_hz": 10}``). A bad value raises
    :class:`~insim.experiments.config.ConfigError` (a ``ValueError``) whose message is the
    command's one line naming the key."""
    from .config import validate

    if keys is not None and not isinstance(keys, Mapping):
        raise TypeError(f"`keys` must be a mapping of keys to values, got {keys!r}")
    tree, given = compose({**dict(keys or {}), **kw}, experiment, config_dir)
    return validate(tree, given)


def derive(spec, keys: Mapping[str, Any] | None = None, **kw: Any):
    """A new validated study: the configuration ``spec`` was built from with ``keys`` set (the
    command's keys as Python values, as :func:`study` takes them; given, like its own)."""
    from .config import validate
    from .study import StudySpec

    if not isinstance(spec, StudySpec):
        raise TypeError(f"`spec` must be a StudySpec (insim.study(...)), got {type(spec).__name__}")
    if keys is not None and not isinstance(keys, Mapping):
        raise TypeError(f"`keys` must be a mapping of keys to values, got {keys!r}")
    if not spec.tree:
        raise ValueError("`spec` was not built from a configuration (insim.study or the command)")
    values = {**dict(keys or {}), **kw}
    tree = copy.deepcopy(spec.tree)
    for key, value in values.items():
        _merge(tree, {key: value})
    return validate(tree, list(dict.fromkeys([*spec.given, *leaves("", values)])))


def overrides(keys: Mapping[str, Any]) -> list[str]:
    """``keys`` (as :func:`study` takes them) as the ``insim`` command's ``key=value``
    arguments (for the command that reproduces a study)."""
    def shown(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if v is None:
            return "null"
        if isinstance(v, list | tuple):
            return "[" + ",".join(shown(x) for x in v) + "]"
        return repr(v) if isinstance(v, float) else str(v)

    return [f"{k}={shown(v)}" for k, v in leaves("", dict(keys)).items()]


def group_file_options(group: str) -> list[str]:
    """The options of ``group`` that ``conf/<group>/`` holds as files."""
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def config_defaults(path: Path = CONF / "config.yaml") -> dict[str, str]:
    """The group options ``conf/config.yaml``'s defaults list chooses (experiment included)."""
    tree = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    assert isinstance(tree, dict)
    out = {}
    for entry in tree.get("defaults", []):
        if isinstance(entry, dict):
            out.update({str(k): str(v) for k, v in entry.items()})
    return out


__all__ = ["DEFAULTS", "GROUPS", "compose", "derive", "experiment_file", "experiment_layers", "leaves",
           "overrides", "read_experiment", "study"]
