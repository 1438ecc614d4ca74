"""The ``insim`` command: a thin Hydra entry around :mod:`insim.montecarlo`.

Before Hydra creates any run directory the composed configuration is validated, so a bad
value stops the command with exit status 2 and one line on stderr naming the key, and
nothing is written. (In a multirun each job is validated when it starts.)
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

CONFIG_MODULE = "insim.conf"
_NO_PREVALIDATE = {"-m", "--multirun", "-h", "--help", "--hydra-help", "--info", "-i", "--cfg",
                   "-c", "--shell-completion", "-sc", "--version", "--resolve", "-p", "--package"}


def error(message: str) -> None:
    print(f"insim: error: {message}", file=sys.stderr)
    sys.exit(2)


def prevalidate(argv: list[str]):
    """Compose and validate the configuration of a single run; exits 2 on a bad value."""
    from hydra import compose, initialize_config_module
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from . import config

    overrides = [a for a in argv if not a.startswith("-")
                 and not a.lstrip("+~").startswith(("hydra.", "hydra/"))]
    try:
        with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
            cfg = compose("config", overrides=overrides)
        return config.validate(cfg)
    except config.ConfigError as e:
        error(str(e))
    except (HydraException, OmegaConfBaseException, ValueError) as e:
        error(" ".join(str(e).split())[:400])


def launch(task: Callable, argv: list[str] | None = None, prog: str = "insim") -> None:
    """Validate, then hand over to Hydra, which calls ``task(spec, cfg, out_dir)``."""
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from . import config

    argv = list(sys.argv[1:] if argv is None else argv)
    if not any(a in _NO_PREVALIDATE or a.startswith("--cfg") for a in argv):
        prevalidate(argv)

    @hydra.main(config_path=f"pkg://{CONFIG_MODULE}", config_name="config", version_base="1.3")
    def _main(cfg):
        try:
            spec = config.validate(cfg)
        except config.ConfigError as e:
            error(str(e))
        return task(spec, cfg, Path(HydraConfig.get().runtime.output_dir))

    sys.argv = [prog] + argv
    _main()


def _experiment(spec, cfg, out_dir: Path):
    from . import montecarlo, report

    if spec.kind == "export":
        from ..simulation import replay, scenario

        e = spec.export
        sc = scenario.build(spec.scenario, spec.seed, e["run"])
        paths = replay.export_scenario(sc, out_dir, e["format"], e["reference_rate_hz"],
                                         spec.imu_datasheet)
        print(f"insim export: run {e['run']} of seed {spec.seed} -> "
              + ", ".join(str(p) for p in paths.values()))
        return
    tables = montecarlo.run_study(spec, out_dir)
    print(report.console_summary(spec, tables, out_dir))


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``insim`` console script."""
    launch(_experiment, argv)


if __name__ == "__main__":
    main()
