"""The ``insim`` command: a thin Hydra entry around :mod:`insim.experiments.montecarlo`.

Before Hydra creates any run or sweep directory, the command line is parsed as Hydra parses
it and the configuration composed as Hydra will compose it (same search path, including
``--config-dir DIR`` and ``hydra.searchpath``, same overrides, Hydra's own included) and
validated, so a bad value stops the command with exit status 2 and one line on stderr naming
the key, and nothing is written. The keys the user gave (command line, own experiment file:
:func:`given_keys`) go to the validation with the configuration: a replay refuses the
simulation keys given to it and acts on some keys only when given. In a multirun (``-m``)
the sweep is expanded with Hydra's own override parser and basic sweeper (comma lists,
``range()``, ``choice()``, ``glob()``, ``hydra.sweeper.params``) and every job is validated
before the first one runs; the line names the job's overrides and the key. insim
instantiates nothing named by a configuration: :func:`check_no_foreign_code` refuses Hydra
callbacks, any ``_target_`` other than the documented launchers and the basic sweeper,
logging classes outside :mod:`logging`, and environment variables that load code. Hydra's
own settings (run and sweep directories, job name, the ``--help`` header) are the group
``conf/hydra/default.yaml``; the schema every key is typed by is registered by
:mod:`insim.conf` when Hydra reads it.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import re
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
"""The launchers a configuration may choose (``hydra/launcher=``): the class of each."""
SWEEPERS = {"basic": "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"}
"""The sweepers a configuration may choose (``hydra/sweeper=``): the class of each."""
LOGGING_CLASSES = ("logging.", "colorlog.")
"""Module prefixes of the classes Hydra's logging configuration may name."""
LOGGING_STREAMS = ("ext://sys.stdout", "ext://sys.stderr")
"""The external objects (``ext://``) Hydra's logging configuration may name."""
CODE_LOADING_ENV = re.compile(r"^(LD_|DYLD_|PYTHON)|^(BASH_ENV|ENV)$")
"""Environment variables ``hydra.job.env_set`` may not set: they make a process (a worker, a
job script) load code."""
MAX_SWEEP_JOBS = 10_000
"""Largest number of jobs of a multirun."""


def error(message: str) -> NoReturn:
    """Print "insim: error: message" (one line) on stderr and exit with status 2."""
    print(f"insim: error: {message}", file=sys.stderr)
    sys.exit(2)


def note(message: str) -> None:
    """Print "insim: note: message" (one line) on stderr."""
    print(f"insim: note: {message}", file=sys.stderr)


@contextlib.contextmanager
def _run_dir_errors() -> Iterator[None]:
    """A run directory that cannot take the results: one line, exit 2 (see
    :mod:`insim.experiments.rundir`)."""
    from .rundir import RunDirError

    try:
        yield
    except RunDirError as e:
        error(str(e))


MESSAGE_INTERRUPTED = "insim: interrupted: rerun the same command to resume"
"""The one line of a Ctrl-C (exit 130)."""


@contextlib.contextmanager
def _interrupt_is_one_line() -> Iterator[None]:
    """Ctrl-C: one line on stderr and exit 130, not a traceback (stored results are intact:
    each is written atomically, so rerunning the same command resumes)."""
    try:
        yield
    except KeyboardInterrupt:
        print(MESSAGE_INTERRUPTED, file=sys.stderr)
        sys.exit(130)


def _claim_run_dir(argv: list[str], spec) -> None:
    """Before Hydra writes anything: check and lock the run directory named on the command
    line (:func:`insim.experiments.montecarlo.claim_run_dir`)."""
    from . import montecarlo

    with _run_dir_errors():
        montecarlo.claim_run_dir(argv, spec)


def _search_path(config_path: str | None = None, config_dir: str | None = None):
    """The config search path of the ``insim`` app, as :func:`hydra.main` builds it: Hydra's
    own configs, ``pkg://insim.conf`` (or ``--config-path``), and ``--config-dir`` before the
    schema."""
    from hydra._internal.utils import create_automatic_config_search_path
    from hydra.core.config_search_path import SearchPathQuery

    from .config import ConfigError

    if config_path is not None and "://" in config_path:
        raise ConfigError(f"`--config-path`: must be a directory, got {config_path!r} (use --config-dir "
                          "DIR to add your own experiment files)")
    path = create_automatic_config_search_path(None, __name__, config_path or f"pkg://{CONFIG_MODULE}")
    if config_dir is not None:
        directory = os.path.abspath(config_dir)
        if not os.path.isdir(directory):
            raise ConfigError(f"`--config-dir`: {directory}: no such directory")
        path.prepend(provider="command-line", path=f"file://{directory}",
                     anchor=SearchPathQuery(provider="schema"))
    return path


@contextlib.contextmanager
def _hydra(search_path) -> Iterator[Any]:
    """A Hydra instance on ``search_path`` (the one :func:`hydra.main` will create), for
    composing; whatever Hydra instance was global before is restored afterwards."""
    from hydra._internal.hydra import Hydra
    from hydra.core.global_hydra import GlobalHydra

    global_hydra = GlobalHydra.instance()
    previous = global_hydra.hydra if global_hydra.is_initialized() else None
    global_hydra.clear()
    try:
        yield Hydra.create_main_hydra2(task_name="insim", config_search_path=search_path)
    finally:
        global_hydra.clear()
        if previous is not None:
            global_hydra.initialize(previous)


def _compose(hydra, config_name: str, overrides: list[str], multirun: bool = False):
    """Hydra's composition of ``overrides`` (Hydra's own config included); every error is a
    one-line :class:`~insim.experiments.config.ConfigError`."""
    from hydra.errors import HydraException
    from hydra.types import RunMode
    from omegaconf.errors import OmegaConfBaseException

    from . import config

    _check_search_path(overrides)
    try:
        return hydra.compose_config(config_name, overrides,
                                    run_mode=RunMode.MULTIRUN if multirun else RunMode.RUN)
    except (HydraException, OmegaConfBaseException, ValueError) as e:  # e.g. seeds=abc
        missing = re.search(r"Could not find 'hydra/launcher/(\w+)'", str(e))
        if missing and missing[1] in LAUNCHERS:
            raise config.ConfigError(f"`hydra/launcher`: the {missing[1]} launcher is not installed; "
                                     "pip install 'insim[cluster]'") from None
        raise config.ConfigError(config.describe(e)) from None


def _check_search_path(overrides: list[str]) -> None:
    """``hydra.searchpath`` may name directories only (``file://``): a ``pkg://`` entry makes
    Hydra import the package, which runs its code (checked before composing)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    from .config import ConfigError

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except HydraException as e:
        raise ConfigError(" ".join(str(e).split())[:400]) from None
    for o in parsed:
        if o.key_or_group == "hydra.searchpath" and not o.is_delete():
            value = o.value()
            for entry in value if isinstance(value, list) else [value]:
                if not (isinstance(entry, str) and entry.startswith("file://")):
                    raise ConfigError(f"`hydra.searchpath`: entries must be directories (file://DIR), "
                                      f"got {entry!r}")


def _walk(node, path: str = "") -> Iterator[tuple[str, str, Any]]:
    """(dotted path, key, value) of every entry of a plain config tree."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        p = f"{path}[{k}]" if isinstance(k, int) else f"{path}.{k}" if path else str(k)
        yield p, str(k), v
        yield from _walk(v, p)


def check_no_foreign_code(cfg) -> None:
    """Refuse a composed configuration (Hydra's part included) that would make Hydra run code
    it names: a Hydra callback; a ``_target_`` anywhere except the classes of the documented
    launchers (:data:`LAUNCHERS`) and sweeper (:data:`SWEEPERS`) in ``hydra.launcher`` and
    ``hydra.sweeper`` (the choice of ``hydra/launcher`` and ``hydra/sweeper`` too); a logging
    class outside :data:`LOGGING_CLASSES` or an ``ext://`` object other than
    :data:`LOGGING_STREAMS` in Hydra's logging configuration; an environment variable of
    ``hydra.job.env_set`` matching :data:`CODE_LOADING_ENV`. Raises a one-line
    :class:`~insim.experiments.config.ConfigError` naming the key."""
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
    for name in ((h.get("job") or {}).get("env_set") or {}):
        if CODE_LOADING_ENV.search(str(name)):
            fail(f"hydra.job.env_set.{name}", "may not be set (it makes a process load code)")


def _leaf_keys(prefix: str, value) -> list[str]:
    """The dotted keys a value given at ``prefix`` sets: a mapping's leaves, else ``prefix``
    (Hydra's own ``hydra`` node and a ``defaults`` list at the root are not keys of insim)."""
    if isinstance(value, dict) and value:
        out = []
        for k, v in value.items():
            if not prefix and k in ("hydra", "defaults"):
                continue
            out += _leaf_keys(f"{prefix}.{k}" if prefix else str(k), v)
        return out
    return [prefix] if prefix else []


def _option_keys(repo, group: str, option: str) -> list[str]:
    """The keys set by the option ``option`` of config group ``group`` (its file's body, at
    its package)."""
    from omegaconf import OmegaConf

    result = repo.load_config(f"{group}/{option}")
    if result is None:
        return []
    package = result.header.get("package")
    prefix = "" if package == "_global_" else group.replace("/", ".") if package in (None, "_group_") \
        else str(package)
    return _leaf_keys(prefix, OmegaConf.to_container(result.config, resolve=False))


def _user_experiment_keys(repo, choice: str) -> list[str]:
    """The keys your own experiment file sets (one outside insim's package, e.g. in
    ``--config-dir``): its body and the options its defaults list chooses. insim's own
    presets give nothing."""
    result = repo.load_config(f"experiment/{choice}")
    if result is None or not str(result.path).startswith("file://"):
        return []
    keys = _option_keys(repo, "experiment", choice)
    from hydra.core.default_element import GroupDefault

    for d in result.defaults_list or []:
        if isinstance(d, GroupDefault) and isinstance(d.value, str) and d.group:
            group = d.group[1:] if d.group.startswith("/") else f"experiment/{d.group}"
            if group != "hydra" and not group.startswith("hydra/"):
                keys += _option_keys(repo, group, d.value)
    return keys


def given_keys(h) -> list[str]:
    """The dotted keys the user gave to a composed run, in order: those set on the command
    line (``key=value``, ``+key=value``, a mapping's leaves; a group choice such as
    ``gnss=none`` gives the keys its file sets), then those set by your own experiment file
    (:func:`_user_experiment_keys`). Not the schema's defaults, insim's presets or Hydra's
    own keys. ``h`` is the composed configuration's ``hydra`` node (or
    :meth:`hydra.core.hydra_config.HydraConfig.get`): its task overrides, choices and config
    sources. See :func:`insim.experiments.config.validate`."""
    from hydra._internal.config_repository import ConfigRepository
    from hydra._internal.config_search_path_impl import ConfigSearchPathImpl
    from hydra.core.override_parser.overrides_parser import OverridesParser

    path = ConfigSearchPathImpl()
    for source in h.runtime.config_sources:
        path.append(source.provider, f"{source.schema}://{source.path}")
    repo = ConfigRepository(config_search_path=path)
    keys: list[str] = []
    for o in OverridesParser.create().parse_overrides(list(h.overrides.task)):
        if o.is_delete() or o.is_hydra_override():
            continue
        key, value = o.key_or_group, o.value()
        if repo.group_exists(key):
            if key != "experiment" and isinstance(value, str):
                keys += _option_keys(repo, key, value)
        else:
            keys += _leaf_keys(key, value)
    choice = (h.runtime.choices or {}).get("experiment")
    if choice:
        keys += _user_experiment_keys(repo, str(choice))
    return list(dict.fromkeys(keys))


def compose_spec(overrides: list[str], config_dir: str | None = None):
    """Compose the configuration of a single run as the ``insim`` command does and validate it.

    ``config_dir`` is ``--config-dir``: a directory searched before insim's own groups (for
    your own ``experiment/*.yaml``); ``hydra.searchpath=[file://DIR]`` among the overrides
    works too. Returns the :class:`~insim.experiments.study.StudySpec`; every problem,
    including those Hydra finds while composing (a value of the wrong type, an unknown
    preset) and foreign code (:func:`check_no_foreign_code`), is a
    :class:`~insim.experiments.config.ConfigError` of one line naming the key.
    """
    from . import config

    with _hydra(_search_path(config_dir=config_dir)) as hydra:
        cfg = _compose(hydra, CONFIG_NAME, list(overrides))
    check_no_foreign_code(cfg)
    return config.validate(cfg, given_keys(cfg.hydra))


def sweep_jobs(hydra, master) -> tuple[list[list[str]], set[str]]:
    """The jobs of a multirun, expanded as Hydra's basic sweeper expands them (with its own
    override parser: comma lists, ``range()``, ``choice()``, ``glob()``, and the sweeper's
    ``params``): the overrides of each job, and the keys that vary. At most
    :data:`MAX_SWEEP_JOBS` jobs (counted before they are listed)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    from .config import ConfigError, fail

    params = master.hydra.sweeper.get("params") or {}
    arguments = [f"{k}={v}" for k, v in params.items()] + list(master.hydra.overrides.task)
    try:
        overrides = OverridesParser.create(config_loader=hydra.config_loader).parse_overrides(arguments)
        n = 1
        for o in overrides:
            if o.is_sweep_override() and o.is_discrete_sweep():
                n *= sum(1 for _ in itertools.islice(o.sweep_string_iterator(), MAX_SWEEP_JOBS + 1))
                if n > MAX_SWEEP_JOBS:
                    fail(o.get_key_element(), f"the sweep has more than {MAX_SWEEP_JOBS} jobs; split it")
        jobs = BasicSweeper.split_arguments(overrides, None)[0]
    except HydraException as e:
        raise ConfigError(" ".join(str(e).split())[:400]) from None
    return jobs, {o.get_key_element() for o in overrides if o.is_sweep_override()}


def prevalidate(argv: list[str]):
    """Parse the command line as Hydra does, compose and validate what it will run; exits 2
    with one line on a bad value, before anything is written.

    Returns the :class:`~insim.experiments.study.StudySpec` of a single run, or None for a
    multirun (every job validated) and for the commands that run nothing (``--help``,
    ``--cfg``, ``--info``, ``--shell-completion``).
    """
    from hydra._internal.utils import get_args_parser
    from hydra.types import RunMode

    from . import config

    parser = get_args_parser()
    parser.error = error  # type: ignore[method-assign]  # one line, exit 2
    args = parser.parse_args(argv)
    if args.help or args.hydra_help or args.cfg or args.info or args.shell_completion:
        return None
    if args.experimental_rerun is not None:
        error("`--experimental-rerun`: not supported by insim (it loads a pickled configuration)")
    name = args.config_name or CONFIG_NAME
    overrides = list(args.overrides)
    try:
        with _hydra(_search_path(args.config_path, args.config_dir)) as hydra:
            multirun = args.multirun
            if not multirun:
                _check_search_path(overrides)
                multirun = hydra.get_mode(config_name=name, overrides=overrides) == RunMode.MULTIRUN
            if not multirun:
                cfg = _compose(hydra, name, overrides)
                check_no_foreign_code(cfg)
                return config.validate(cfg, given_keys(cfg.hydra))
            master = _compose(hydra, name, overrides, multirun=True)
            check_no_foreign_code(master)
            jobs, swept = sweep_jobs(hydra, master)
            for i, job in enumerate(jobs):
                try:
                    cfg = _compose(hydra, name, list(master.hydra.overrides.hydra) + list(job))
                    check_no_foreign_code(cfg)
                    config.validate(cfg, given_keys(cfg.hydra))
                except config.ConfigError as e:
                    varied = [o for o in job if o.partition("=")[0].lstrip("+~") in swept]
                    raise config.ConfigError(f"sweep job {i + 1} of {len(jobs)} ({' '.join(varied)}): {e}"
                                             ) from None
            return None
    except config.ConfigError as e:
        error(str(e))


def launch(task: Callable, argv: list[str] | None = None, prog: str = "insim") -> None:
    """Validate, then hand over to Hydra, which calls ``task(spec, cfg, out_dir)`` (for each
    job of a sweep); at the end, stop the parallel workers (:func:`montecarlo.stop_workers`).
    The entry point of a command (``insim`` and the studies), not a library call."""
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from . import config, montecarlo

    argv = list(sys.argv[1:] if argv is None else argv)
    with _interrupt_is_one_line():
        spec = prevalidate(argv)
        if spec is not None:
            _claim_run_dir(argv, spec)

    @hydra.main(config_path=f"pkg://{CONFIG_MODULE}", config_name=CONFIG_NAME, version_base="1.3")
    def _main(cfg):
        try:
            check_no_foreign_code(cfg)
            spec = config.validate(cfg, given_keys(HydraConfig.get()))
        except config.ConfigError as e:
            error(str(e))
        for line in spec.notes:
            note(line)
        if spec.n_jobs != cfg.n_jobs:
            note(f"`n_jobs`: {cfg.n_jobs} workers capped at the {spec.n_jobs} cores of this machine "
                 "(results do not depend on n_jobs)")
        out_dir = Path(HydraConfig.get().runtime.output_dir)
        with _run_dir_errors(), montecarlo.guard_run_dir(out_dir, spec):
            return task(spec, cfg, out_dir)

    sys.argv = [prog] + argv
    with _interrupt_is_one_line():
        try:
            _main()
        finally:  # at the end of the command, not of each job of a sweep; after a Ctrl-C too
            montecarlo.stop_workers()


def _experiment(spec, cfg, out_dir: Path):
    from . import outputs, report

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
    tables = outputs.run(spec, out_dir, out_dir / "figures" if spec.figures else None)
    print(report.console_summary(spec, tables, out_dir))


def main(argv: list[str] | None = None) -> None:
    """The ``insim`` command (``argv`` default: the command line)."""
    launch(_experiment, argv)


def command() -> NoReturn:
    """Entry point of the ``insim`` console script: :func:`main`, then :func:`quick_exit`,
    also when it stops early (an error: 2, Ctrl-C: 130, ``--help``: 0), so no interpreter
    teardown follows an interrupt (the interrupted calls' objects, which the exception keeps
    alive, were released there after loky's resource tracker had been stopped, which then
    reported the worker pool's semaphores as leaked; a rarer report of that kind remains,
    loky's own race)."""
    try:
        main()
    except SystemExit as e:
        quick_exit(_status(e.code))
    except KeyboardInterrupt:  # before the command's own scope: while it imports Hydra, numba
        print(MESSAGE_INTERRUPTED, file=sys.stderr)
        quick_exit(130)
    quick_exit(0)


def _status(code: object) -> int:
    """The exit status of ``sys.exit(code)``, as the interpreter takes it (a message is
    printed on stderr and gives 1)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def quick_exit(status: int) -> NoReturn:
    """End a command whose work is done and written, as the interpreter would but without
    its teardown of every module a study loaded (pandas, scipy, matplotlib, numba), which
    frees what the process is about to drop anyway: about 0.4 s of every command. It waits
    for the threads still running but daemons and the imports thread (which has nothing to
    finish; normally none is left), flushes the standard streams, runs the exit handlers
    (logging's, multiprocessing's) and flushes again; a failed flush makes a zero status
    120, as at the interpreter's own exit. The command's worker processes
    are stopped before (:func:`launch`). For the entry point of a command only (the process
    ends), never for a library call. A Ctrl-C from here on is ignored."""
    import atexit
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # all is written: no traceback from here on
    from .montecarlo import IMPORTS_THREAD  # no work of its own: not waited for

    for thread in threading.enumerate():
        if (thread is not threading.current_thread() and not thread.daemon
                and thread.name != IMPORTS_THREAD):
            thread.join()
    failed = False

    def flush():
        nonlocal failed
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # a closed pipe (insim | head), a full disk
                failed = True

    flush()
    atexit._run_exitfuncs()
    flush()
    os._exit(120 if failed and status == 0 else status)


if __name__ == "__main__":
    command()
