"""The ``insim`` command: Hydra at the edge, :func:`insim.experiments.montecarlo.run_study`
inside.

Before Hydra creates any run or sweep directory, the configuration is composed with Hydra's
public compose API (:func:`hydra.compose`, the same search path: insim's config module, then
``--config-dir`` and ``hydra.searchpath``) and checked: the keys by
:func:`insim.experiments.config.validate` (the study is built from them), Hydra's own
settings by :func:`check_hydra` (nothing a configuration names is run, and nothing is written
outside the run directory). A bad value stops the command with exit status 2 and one line on
stderr naming the key (and the file, for a key set in your own experiment file), and nothing
is written. In a multirun (``-m``) every job of the sweep is expanded with Hydra's override
parser (comma lists, ``range()``, ``choice()``, ``glob()``, ``hydra.sweeper.params``) and
checked before the first one runs; the line names the job. Then :func:`hydra.main` runs
the task (for each job of a sweep), which builds the same study again from Hydra's
configuration and runs it.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import itertools
import os
import re
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn

CONFIG_MODULE = "insim.conf"
CONFIG_NAME = "config"
LAUNCHERS = {
    "basic": "hydra._internal.core_plugins.basic_launcher.BasicLauncher",
    "joblib": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher",
    "submitit_local": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher",
    "submitit_slurm": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher",
}
"""The launchers a configuration may choose (``hydra/launcher=``): the class each names."""
SWEEPERS = {"basic": "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"}
"""The sweepers a configuration may choose (``hydra/sweeper=``): the class each names."""
LOGGING_CLASSES = ("logging.", "colorlog.")
"""Module prefixes of the classes Hydra's logging configuration may name."""
LOGGING_STREAMS = ("ext://sys.stdout", "ext://sys.stderr")
"""The external objects (``ext://``) Hydra's logging configuration may name."""
RUN_DIR = "${hydra.runtime.output_dir}/"
"""What a log file's name must start with: it is written inside the run directory."""
CODE_LOADING_ENV = re.compile(r"^(LD_|DYLD_|PYTHON)|^(BASH_ENV|ENV)$")
"""Environment variables ``hydra.job.env_set`` may not set: they make a process load code."""
INSIM_GROUPS = ("trajectory", "imu", "gnss", "model", "camera", "experiment")
"""insim's configuration groups (a choice must be the name of one of their files)."""
OPTION_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
MAX_SWEEP_JOBS = 10_000
"""Largest number of jobs of a multirun."""
MESSAGE_INTERRUPTED = "insim: interrupted: rerun the same command to resume"
"""The one line of a Ctrl-C (exit 130)."""


def error(message: str) -> NoReturn:
    """Print "insim: error: message" (one line) on stderr and exit with status 2."""
    print(f"insim: error: {' '.join(str(message).split())}", file=sys.stderr)
    sys.exit(2)


def note(message: str) -> None:
    """Print "insim: note: message" (one line) on stderr."""
    print(f"insim: note: {message}", file=sys.stderr)


@contextlib.contextmanager
def one_line_errors() -> Iterator[None]:
    """A bad value, a run directory that cannot take the results or a broken pipe: one line
    and exit 2; a Ctrl-C: one line and exit 130, not a traceback (stored results are
    intact: each is written atomically, so rerunning the same command resumes)."""
    from .config import ConfigError
    from .rundir import RunDirError
    from .study import StudyError

    try:
        yield
    except (ConfigError, RunDirError, StudyError) as e:
        error(str(e))
    except KeyboardInterrupt as e:
        _interrupted(e)
    except OSError as e:
        if e.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EIO):
            raise
        where = f" {e.filename}" if e.filename else ""
        print(f"insim: error: cannot write{where}: {e.strerror} (what was written before is intact: "
              "make room and rerun the same command to resume)", file=sys.stderr)
        sys.exit(1)


def _interrupted(e: BaseException) -> NoReturn:
    """One line and the shell's status for a Ctrl-C (130) or a SIGTERM/SIGHUP (128 + signal)."""
    from ..base.files import Terminated

    if isinstance(e, Terminated):
        import signal

        name = signal.Signals(e.signum).name
        print(f"insim: terminated ({name}): rerun the same command to resume", file=sys.stderr)
        sys.exit(128 + e.signum)
    print(MESSAGE_INTERRUPTED, file=sys.stderr)
    sys.exit(130)


# --- the command line -----------------------------------------------------------------------
def parser() -> argparse.ArgumentParser:
    """Hydra's flags, parsed as Hydra parses them (its ``--help`` describes them)."""
    p = argparse.ArgumentParser(prog="insim", add_help=False)
    p.error = error  # type: ignore[method-assign]  # one line, exit 2
    p.add_argument("overrides", nargs="*")
    for flag in (("--help", "-h"), ("--hydra-help",), ("--version",), ("--resolve",), ("--run", "-r"),
                 ("--multirun", "-m"), ("--shell-completion", "-sc")):
        p.add_argument(*flag, action="store_true")
    p.add_argument("--cfg", "-c", choices=["job", "hydra", "all"])
    p.add_argument("--package", "-p")
    for flag in (("--config-path", "-cp"), ("--config-name", "-cn"), ("--config-dir", "-cd"),
                 ("--experimental-rerun",)):
        p.add_argument(*flag)
    p.add_argument("--info", "-i", const="all", nargs="?",
                   choices=["all", "config", "defaults", "defaults-tree", "plugins", "searchpath"])
    return p


# --- composing with Hydra's public API -------------------------------------------------------
def _config_dir(config_dir: str | None) -> str | None:
    if config_dir is None:
        return None
    directory = os.path.abspath(config_dir)
    if not os.path.isdir(directory):
        from .config import ConfigError

        raise ConfigError(f"`--config-dir`: {directory}: no such directory")
    return directory


@contextlib.contextmanager
def _composing() -> Iterator[None]:
    """Hydra initialised on insim's config module for :func:`hydra.compose` (whatever Hydra
    instance was global before is restored afterwards)."""
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    g = GlobalHydra.instance()
    previous = g.hydra if g.is_initialized() else None
    g.clear()
    try:
        with initialize_config_module(CONFIG_MODULE, version_base="1.3", job_name="insim"):
            yield
    finally:
        g.clear()
        if previous is not None:
            g.initialize(previous)


def _parse(overrides: list[str]) -> list:
    """Hydra's parse of the overrides (a syntax error is one line)."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    from .config import ConfigError

    loader = GlobalHydra.instance().config_loader() if GlobalHydra.instance().is_initialized() else None
    try:
        return OverridesParser.create(config_loader=loader).parse_overrides(list(overrides))
    except HydraException as e:
        raise ConfigError(" ".join(str(e).split())[:400]) from None


def _with_config_dir(overrides: list[str], config_dir: str | None) -> list[str]:
    """``--config-dir DIR`` as Hydra applies it: one more entry of ``hydra.searchpath``."""
    if config_dir is None:
        return list(overrides)
    entries = []
    rest = []
    for o in overrides:
        key, sep, value = o.partition("=")
        if sep and key.lstrip("+") == "hydra.searchpath":
            entries += [v.strip() for v in value.strip("[]").split(",") if v.strip()]
        else:
            rest.append(o)
    return rest + [f"hydra.searchpath=[{','.join(entries + ['file://' + config_dir])}]"]


def _compose(overrides: list[str], multirun: bool = False):
    """Hydra's composition (its own configuration included, as :func:`hydra.main` will see
    it); every error is one line naming the key, and the file for one of your own files."""
    from hydra import compose
    from hydra.core.hydra_config import HydraConfig
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from . import config

    for o in _parse(overrides):
        if o.key_or_group == "hydra.searchpath" and not o.is_delete():
            value = o.value()
            for entry in value if isinstance(value, list) else [value]:
                if not (isinstance(entry, str) and entry.startswith("file://")):
                    config.fail("hydra.searchpath",
                                f"entries must be directories (file://DIR), got {entry!r}")
        if o.key_or_group in INSIM_GROUPS and not (o.is_sweep_override() or o.is_delete()):
            _check_option(o.key_or_group, o.value())
    _experiment_files(list(overrides))
    try:
        cfg = compose(CONFIG_NAME, list(overrides), return_hydra_config=True)
    except (HydraException, OmegaConfBaseException, ValueError) as e:
        raise config.ConfigError(_composition_error(e, list(overrides))) from None
    except Exception as e:  # a YAML syntax error of a file: the file and line
        if type(e).__module__.startswith("yaml"):
            raise config.ConfigError(" ".join(str(e).split())[:400]) from None
        raise
    if multirun:
        from omegaconf import open_dict

        with open_dict(cfg):
            cfg.hydra.mode = "MULTIRUN"
    HydraConfig.instance().set_config(cfg)  # for ${hydra:...} as the run resolves it
    return cfg


def _check_option(group: str, option) -> None:
    from .config import fail

    if not (isinstance(option, str) and OPTION_NAME.match(option)):
        fail(group, f"must be the name of an option of the group {group} (a file of conf/{group}/), "
                    f"got {option!r}")


def _composition_error(e: BaseException, overrides: list[str]) -> str:
    """One line for an error of Hydra's composition, naming the key and, when Hydra says
    which config file it was reading, that file."""
    from .config import describe, unknown_key

    text = str(e)
    missing = re.search(r"Could not find 'hydra/launcher/(\w+)'", text)
    if missing and missing[1] in LAUNCHERS:
        return f"`hydra/launcher`: the {missing[1]} launcher is not installed; pip install 'insim[cluster]'"
    chain = []  # an override of an unknown key: the key is named by the cause
    cause: BaseException | None = e
    while cause is not None:
        chain.append(str(cause))
        cause = cause.__cause__
    unknown = re.search(r"Key '([^']+)' not in '\w+'", "\n".join(chain))
    full_key = re.search(r"full_key: (\S+)", "\n".join(chain))
    message = describe(e)
    if unknown:
        key = full_key[1] if full_key else unknown[1]
        message = unknown_key(key)
    where = re.search(r"In '([^']+)'", text)
    if where:
        path = _config_file(where[1], overrides)
        body = message.split(": ", 1)[1] if message.startswith("In ") else message
        message = f"{path or where[1] + '.yaml'}: {body}"
    return message


def _config_file(name: str, overrides: list[str]) -> Path | None:
    """The file of config ``name`` (``experiment/mine``) on the search path of ``overrides``."""
    from .compose import CONF

    for d in [CONF, *_searchpath(overrides)]:
        if (d / f"{name}.yaml").is_file():
            return d / f"{name}.yaml"
    return None


def _experiment_files(overrides: list[str]) -> None:
    """Your own experiment file (and those it extends), read before Hydra composes it: its
    form, the ``@package`` line, its YAML (a syntax error: the file and line)."""
    from .compose import experiment_layers

    choice = None
    for o in _parse(overrides):
        if o.key_or_group == "experiment" and not o.is_sweep_override() and isinstance(o.value(), str):
            choice = o.value()
    if choice is not None:
        experiment_layers(choice, _searchpath(overrides))


def _searchpath(overrides: list[str]) -> list[Path]:
    """The directories of ``hydra.searchpath`` among ``overrides``."""
    dirs = []
    for o in overrides:
        key, sep, value = o.partition("=")
        if sep and key.lstrip("+") == "hydra.searchpath":
            dirs += [Path(v.strip().removeprefix("file://")) for v in value.strip("[]").split(",")
                     if v.strip()]
    return dirs


# --- Hydra's own settings ----------------------------------------------------------------------
def _walk(node, path: str = "") -> Iterator[tuple[str, str, Any]]:
    """(dotted path, key, value) of every entry of a plain config tree."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        p = f"{path}[{k}]" if isinstance(k, int) else f"{path}.{k}" if path else str(k)
        yield p, str(k), v
        yield from _walk(v, p)


def check_hydra(cfg) -> None:
    """Refuse a composed configuration (Hydra's part included) that would make Hydra run code
    it names or write outside the run directory: a Hydra callback; a ``_target_`` anywhere
    except the classes of the documented launchers (:data:`LAUNCHERS`) and sweeper
    (:data:`SWEEPERS`); a logging class outside :data:`LOGGING_CLASSES`, an ``ext://``
    object other than :data:`LOGGING_STREAMS`, or a log file outside the run directory; an
    ``hydra.output_subdir`` that leaves it; an environment variable of ``hydra.job.env_set``
    matching :data:`CODE_LOADING_ENV`; a group option that is not a file of its group; the
    Slurm launcher without Slurm. Raises a one-line ConfigError naming the key."""
    from omegaconf import OmegaConf

    from .config import fail

    tree = OmegaConf.to_container(cfg, resolve=False)
    assert isinstance(tree, dict)
    h = tree.get("hydra") or {}
    for slot in ("callbacks", "launcher", "sweeper", "job_logging", "hydra_logging"):
        if isinstance(h.get(slot), str):
            fail(f"hydra.{slot}", f"must be a configuration, not an interpolation or a name, got {h[slot]!r}")
    for name in h.get("callbacks") or {}:
        fail(f"hydra.callbacks.{name}", "insim runs no Hydra callbacks (a callback runs code the "
                                        "configuration names)")
    choices = (h.get("runtime") or {}).get("choices") or {}
    for group, allowed in (("hydra/launcher", LAUNCHERS), ("hydra/sweeper", SWEEPERS)):
        if choices.get(group, "basic") not in allowed:
            fail(group, f"must be {' or '.join(allowed)}, got {choices[group]!r}")
    if choices.get("hydra/launcher") == "submitit_slurm" and shutil.which("sbatch") is None:
        fail("hydra/launcher", "submitit_slurm submits jobs to Slurm, but this machine has no Slurm "
                               "(sbatch not found); use submitit_local or joblib")
    for group in INSIM_GROUPS:
        if isinstance(choices.get(group), str):
            _check_option(group, choices[group])
    for path, key, value in _walk(tree):
        if key == "_target_":
            slot = path.removesuffix("._target_")
            classes = {"hydra.launcher": LAUNCHERS, "hydra.sweeper": SWEEPERS}.get(slot)
            if classes is None:
                fail(path, f"insim instantiates nothing a configuration names; remove it (got {value!r})")
            if value not in classes.values():
                fail(path, f"must be the class of the {slot.split('.')[1]} "
                           f"{' or '.join(classes)}, got {value!r}")
        elif key == "()" and not path.startswith(("hydra.job_logging.", "hydra.hydra_logging.")):
            fail(path, f"insim instantiates nothing a configuration names; remove it (got {value!r})")
    for section in ("job_logging", "hydra_logging"):
        for path, key, value in _walk(h.get(section) or {}, f"hydra.{section}"):
            if key in ("class", "()") and not (isinstance(value, str) and value.startswith(LOGGING_CLASSES)):
                fail(path, f"must be a class of Python's logging module, got {value!r}")
            if isinstance(value, str) and value.startswith("ext://") and value not in LOGGING_STREAMS:
                fail(path, f"must be {' or '.join(LOGGING_STREAMS)}, got {value!r}")
            if key == "filename" and not (isinstance(value, str) and value.startswith(RUN_DIR)
                                          and ".." not in Path(value).parts):
                fail(path, f"a log file must be written inside the run directory ({RUN_DIR}<name>.log), "
                           f"got {value!r}")
    subdir = h.get("output_subdir")
    if subdir is not None and (not isinstance(subdir, str) or Path(subdir).is_absolute()
                               or ".." in Path(subdir).parts or subdir in ("", ".")):
        fail("hydra.output_subdir", f"must be a directory name inside the run directory (or null), "
                                    f"got {subdir!r}")
    for name in ((h.get("job") or {}).get("env_set") or {}):
        if CODE_LOADING_ENV.search(str(name)):
            fail(f"hydra.job.env_set.{name}", "may not be set (it makes a process load code)")


check_no_foreign_code = check_hydra  # the name the studies and older tests use


# --- the keys the user gave -------------------------------------------------------------------
def _option_file(sources, group: str, option: str) -> Path | None:
    """The file of option ``option`` of ``group`` on the search path (None: none, or one that
    is not a file on disk)."""
    from .compose import CONF

    for source in sources:
        if source.schema == "file":
            base = Path(source.path)
        elif source.schema == "pkg" and source.path == CONFIG_MODULE:
            base = CONF
        else:
            continue
        path = base / group / f"{option}.yaml"
        if path.is_file():
            return path
    return None


def _file_keys(path: Path, group: str) -> list[str]:
    """The keys an option file sets, at its package (``# @package _global_``: the root)."""
    from omegaconf import OmegaConf

    from .compose import leaves

    text = path.read_text()
    tree = OmegaConf.to_container(OmegaConf.create(text), resolve=False) if text.strip() else {}
    tree = {k: v for k, v in (tree or {}).items() if k not in ("defaults", "hydra")}  # type: ignore[union-attr]
    glob = text.lstrip().startswith("# @package _global_")
    return list(leaves("" if glob else group.replace("/", "."), tree))


def _user_dirs(h) -> list[Path]:
    """The directories of your own configuration files on the search path."""
    return [Path(s.path) for s in h.runtime.config_sources if s.schema == "file"]


def given_keys(h) -> list[str]:
    """The dotted keys the user gave to a composed run, in order: those set on the command
    line (``key=value``, ``+key=value``, a mapping's leaves; a group choice such as
    ``gnss=none`` gives the keys its file sets), then those set by your own experiment files
    (those outside insim's package: their keys and the options their defaults lists choose).
    Not the schema's defaults, insim's presets or Hydra's own keys. ``h`` is the composed
    configuration's ``hydra`` node (its task overrides, choices and config sources). See
    :func:`insim.experiments.config.validate`."""
    from .compose import experiment_keys, experiment_layers, leaves

    sources = list(h.runtime.config_sources)
    keys: list[str] = []
    from omegaconf import OmegaConf

    task = OmegaConf.to_container(h.overrides.task, resolve=False)  # as typed: ${...} unresolved
    for o in _parse(list(task)):  # type: ignore[arg-type]
        if o.is_delete() or o.is_hydra_override():
            continue
        key, value = o.key_or_group, o.value()
        if key in INSIM_GROUPS:
            if key != "experiment" and isinstance(value, str):
                path = _option_file(sources, key, value)
                keys += _file_keys(path, key) if path is not None else []
        else:
            keys += list(leaves(key, value))
    choice = (h.runtime.choices or {}).get("experiment")
    if choice:
        keys += experiment_keys(experiment_layers(str(choice), _user_dirs(h)))
    return list(dict.fromkeys(keys))


def spec_of(cfg, h=None):
    """The :class:`~insim.experiments.study.StudySpec` of a composed configuration (``h``: its
    ``hydra`` node, default ``cfg.hydra``), after :func:`check_hydra`; a bad value of your own
    experiment file is named with the file."""
    from omegaconf import OmegaConf, open_dict

    from . import config
    from .compose import experiment_keys, experiment_layers

    if h is not None:  # the task's configuration: Hydra's node beside it
        cfg = cfg.copy()
        with open_dict(cfg):
            cfg.hydra = OmegaConf.create(OmegaConf.to_container(h, resolve=False))
    check_hydra(cfg)
    choice = (cfg.hydra.runtime.choices or {}).get("experiment")
    layers = experiment_layers(str(choice), _user_dirs(cfg.hydra)) if choice else []
    given = given_keys(cfg.hydra)
    try:
        return config.validate(cfg, given)
    except config.ConfigError as e:
        key = re.match(r"`([^`\[]+)", str(e))
        for layer in reversed(layers):
            if key and key[1] in experiment_keys([layer]):
                raise config.ConfigError(f"{layer[0]}: {e}") from None
        raise


def compose_spec(overrides: list[str], config_dir: str | None = None):
    """Compose the configuration of a single run as the ``insim`` command does and validate it.

    ``config_dir`` is ``--config-dir``: a directory searched after insim's own groups (for
    your own ``experiment/*.yaml``); ``hydra.searchpath=[file://DIR]`` among the overrides
    works too. Returns the :class:`~insim.experiments.study.StudySpec`; every problem is a
    :class:`~insim.experiments.config.ConfigError` of one line naming the key.
    """
    overrides = _with_config_dir(list(overrides), _config_dir(config_dir))
    with _composing():
        return spec_of(_compose(overrides))


# --- sweeps ------------------------------------------------------------------------------------
def sweep_jobs(master, task: list[str]) -> tuple[list[list[str]], set[str]]:
    """The jobs of a multirun, as Hydra's basic sweeper expands them (``hydra.sweeper.params``
    of the configuration ``master`` first, then the command line's ``task`` overrides; the
    Cartesian product in their order): the overrides of each job, and the keys that vary. At
    most :data:`MAX_SWEEP_JOBS` jobs."""
    from .config import fail

    params = master.hydra.sweeper.get("params") or {}
    arguments = [f"{k}={v}" for k, v in params.items()] + list(task)
    final: dict[str, list[str]] = {}
    n = 1
    for o in _parse(arguments):
        key = o.get_key_element()
        if o.is_sweep_override():
            if not o.is_discrete_sweep():
                fail(key, "the basic sweeper takes lists, range(), choice() and glob() only")
            values = list(itertools.islice(o.sweep_string_iterator(), MAX_SWEEP_JOBS + 1))
            final[key] = [f"{key}={v}" for v in values]
        else:
            final[key] = [f"{key}={o.get_value_element_as_str()}"]
        n = 1
        for v in final.values():
            n *= len(v)
        if n > MAX_SWEEP_JOBS:
            fail(o.key_or_group, f"the sweep has more than {MAX_SWEEP_JOBS} jobs; split it")
    swept = {o.key_or_group for o in _parse(arguments) if o.is_sweep_override()}
    return [list(job) for job in itertools.product(*final.values())], swept


def prevalidate(argv: list[str]):
    """Parse the command line as Hydra does, compose and validate what it will run; exits 2
    with one line on a bad value, before anything is written.

    Returns the :class:`~insim.experiments.study.StudySpec` of a single run, or None for a
    multirun (every job validated) and for the commands that run nothing (``--help``,
    ``--cfg``, ``--info``, ``--version``).
    """
    return _prevalidated(argv)[0]


def _prevalidated(argv: list[str]):
    """:func:`prevalidate`, and the run directory of a single run when it is known before
    Hydra makes it (:func:`_run_dir`), else None."""
    from . import config, montecarlo, rundir

    args = parser().parse_args(argv)
    if args.help or args.hydra_help or args.cfg or args.info or args.version:
        return None, None
    if args.shell_completion:
        if not any(o.split("=")[0] in ("install", "uninstall", "query") for o in args.overrides):
            error("`--shell-completion`: give install=bash (or zsh, fish), or uninstall=bash")
        return None, None
    if args.experimental_rerun is not None:
        error("`--experimental-rerun`: not supported by insim (it loads a pickled configuration)")
    for flag, value in (("--config-path", args.config_path), ("--config-name", args.config_name)):
        if value is not None:
            error(f"`{flag}`: not supported by insim (use --config-dir DIR to add your own experiment files)")
    try:
        overrides = _with_config_dir(list(args.overrides), _config_dir(args.config_dir))
        with _composing():
            parsed = _parse(overrides)
            fixed = [s for s, o in zip(overrides, parsed, strict=True) if not o.is_sweep_override()]
            if not args.multirun:
                cfg = _compose(overrides)  # a sweep without -m: Hydra's own one line
                if str(cfg.hydra.mode) != "RunMode.MULTIRUN" and str(cfg.hydra.mode) != "MULTIRUN":
                    spec = spec_of(cfg)
                    _schedulers_answer([spec])
                    return spec, _run_dir(cfg)
            master = _compose(fixed, multirun=True)
            check_hydra(master)
            hydra_part = [s for s, o in zip(overrides, parsed, strict=True) if o.is_hydra_override()]
            task_part = [s for s, o in zip(overrides, parsed, strict=True) if not o.is_hydra_override()]
            jobs, swept = sweep_jobs(master, task_part)
            sweep_dir = _run_dir(master, "sweep")
            if sweep_dir is not None:
                rundir.check_run_dir(sweep_dir, figures=False, key="hydra.sweep.dir")
            specs = []
            for i, job in enumerate(jobs):
                try:
                    cfg = _compose([*hydra_part, *job, f"hydra.job.num={i}"], multirun=True)
                    specs.append(spec_of(cfg))
                    if sweep_dir is not None:  # the job's directory, as Hydra will name it
                        montecarlo.check_out_dir(sweep_dir / str(cfg.hydra.sweep.subdir), specs[-1],
                                                 run_dir=True)
                except (config.ConfigError, rundir.RunDirError) as e:
                    varied = [o for o in job if o.partition("=")[0].lstrip("+~") in swept]
                    raise config.ConfigError(f"sweep job {i + 1} of {len(jobs)} ({' '.join(varied)}): {e}"
                                             ) from None
            _schedulers_answer(specs)
            return None, None
    except config.ConfigError as e:
        error(str(e))


def _schedulers_answer(specs) -> None:
    """Ask every dask scheduler the studies name (``dask_address``) before Hydra makes a run
    directory (:func:`insim.experiments.montecarlo.connect`: a StudyError when one does not
    answer)."""
    from .montecarlo import connect

    for address in dict.fromkeys(s.dask_address for s in specs if s.backend == "dask" and s.dask_address):
        connect(address).close()


def _run_dir(cfg, mode: str = "run") -> Path | None:
    """The run directory of a composed single run (``mode`` "sweep": the sweep directory of a
    multirun) when it is known before Hydra makes it (not one named by the time,
    ``${now:...}``, which Hydra creates new), resolved as Hydra will."""
    from omegaconf import OmegaConf

    from .config import describe, fail

    node = OmegaConf.to_container(cfg.hydra[mode], resolve=False)
    raw = str(node.get("dir")) if isinstance(node, dict) else ""
    if "${now:" in raw:
        return None
    try:
        return Path(str(cfg.hydra[mode].dir))
    except Exception as e:
        fail(f"hydra.{mode}.dir", describe(e))


def launch(task: Callable, argv: list[str] | None = None, prog: str = "insim") -> None:
    """Validate, claim the run directory, then hand over to Hydra, which calls ``task(spec,
    cfg, out_dir)`` (for each job of a sweep). The entry point of a command (``insim`` and
    the studies), not a library call."""
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from . import montecarlo

    argv = list(sys.argv[1:] if argv is None else argv)
    with one_line_errors():
        spec, out_dir = _prevalidated(argv)
        if spec is not None and out_dir is not None:
            montecarlo.claim_run_dir(out_dir, spec)

    @hydra.main(config_path=f"pkg://{CONFIG_MODULE}", config_name=CONFIG_NAME, version_base="1.3")
    def _main(cfg):
        with one_line_errors():
            spec = spec_of(cfg, HydraConfig.get())
            for line in spec.notes:
                if line.startswith("WARNING: "):
                    print(f"insim: warning: {line.removeprefix('WARNING: ')}", file=sys.stderr)
                else:
                    note(line)
            if spec.n_jobs != cfg.n_jobs:
                note(f"`n_jobs`: {cfg.n_jobs} workers capped at the {spec.n_jobs} cores of this machine "
                     "(results do not depend on n_jobs)")
            out_dir = Path(HydraConfig.get().runtime.output_dir)
            try:
                with montecarlo.guard_run_dir(out_dir, spec):
                    return task(spec, cfg, out_dir)
            except BrokenPipeError:  # `insim | head`: the reader left while the job printed
                _quiet_stdout()      # (Hydra would report it as the job's error, with a traceback)
                sys.exit(0)

    sys.argv = [prog] + argv
    with one_line_errors():
        _main()


def study_options(prog: str, parse: Callable, argv: list[str]):
    """A study script's own ``key=value`` arguments: ``parse(argv)`` (returning the options
    and the other arguments), a ``ValueError`` one line ``<prog>: error: ...`` and exit 2."""
    try:
        return parse(argv)
    except ValueError as e:
        print(f"{prog}: error: {' '.join(str(e).split())}", file=sys.stderr)
        sys.exit(2)


def numeric_options(prog: str, keys: dict, argv: list[str]) -> dict:
    """A script's ``key=value`` arguments, each a key of ``keys`` (name: (type, smallest,
    largest, default)), by :func:`study_options`: a bad one is one line and exit 2."""
    def parse(argv: list[str]) -> dict:
        out = {k: v[3] for k, v in keys.items()}
        for a in argv:
            key, sep, value = a.partition("=")
            if not sep or key not in keys:
                raise ValueError(f"`{a}`: expected key=value with a key of {', '.join(keys)}")
            kind, lo, hi, _ = keys[key]
            try:
                v = kind(value)
            except ValueError:
                raise ValueError(f"`{key}`: must be {'an integer' if kind is int else 'a number'}, "
                                 f"got {value!r}") from None
            if not lo <= v <= hi:
                raise ValueError(f"`{key}`: must lie in [{lo:g}, {hi:g}], got {value}")
            out[key] = v
        return out

    return study_options(prog, parse, argv)


def launch_study(task: Callable, argv: list[str], prog: str, defaults: dict | None = None) -> None:
    """:func:`launch` for a study script: into ``outputs/<prog>/<time>`` unless
    ``hydra.run.dir`` is given, with the study's ``defaults`` (key: value) for keys not
    given."""
    extra = [f"{key}={value}" for key, value in (defaults or {}).items()
             if not any(a.lstrip("+").startswith(f"{key}=") for a in argv)]
    if not any(a.startswith("hydra.run.dir=") for a in argv):
        extra.append(f"hydra.run.dir=outputs/{prog}/${{now:%Y-%m-%d_%H-%M-%S}}")
    launch(task, extra + list(argv), prog=prog)  # first: a flag such as --cfg may end argv


def _experiment(spec, cfg, out_dir: Path):
    from . import montecarlo, report

    if spec.kind == "export":
        from ..simulation import replay, scenario

        e = spec.export
        sc = scenario.build(spec.scenario, spec.seed, e["run"])
        paths = replay.export_scenario(sc, out_dir, e["format"], e["reference_rate_hz"],
                                       spec.imu_datasheet, init_sd=spec.config.get("init"),
                                       lever_arm_sd_m=spec.config["gnss"]["lever_arm_sd_m"],
                                       skip_s=spec.skip_s)
        print(f"insim export: run {e['run']} of seed {spec.seed} -> "
              + ", ".join(str(p) for p in paths.values()))
        return
    result = montecarlo.run_study(spec, out_dir, figures=spec.figures)
    print(report.console_summary(result, out_dir))


def main(argv: list[str] | None = None) -> None:
    """The ``insim`` command (``argv`` default: the command line)."""
    launch(_experiment, argv)


def command() -> None:
    """Entry point of the ``insim`` console script: :func:`main`, with a Ctrl-C before the
    command's own scope (while it imports Hydra and numba) one line too, SIGTERM and SIGHUP
    handled as a Ctrl-C (:func:`insim.base.files.stop_on_termination`), and a closed output
    pipe (``insim | head``) a quiet end."""
    from ..base.files import stop_on_termination

    stop_on_termination()
    try:
        main()
    except KeyboardInterrupt as e:
        _interrupted(e)
    except BrokenPipeError:
        _quiet_stdout()
        sys.exit(0)
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        _quiet_stdout()


def _quiet_stdout() -> None:
    """After the reader of stdout has gone: point stdout at /dev/null, so the interpreter's
    final flush raises nothing (Python's documented way, see the signal module's notes on
    SIGPIPE)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


if __name__ == "__main__":
    command()
