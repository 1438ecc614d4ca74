"""insim's Hydra configuration: ``config.yaml`` and the groups ``hydra/ trajectory/ imu/ gnss/
model/ experiment/``.

Importing this package, as Hydra does to read it, registers the schema
:class:`insim.experiments.config.Config` in Hydra's ConfigStore as ``insim_schema``, the first
entry of ``config.yaml``'s defaults list. It gives every key its type and default, so
``config.yaml`` and the presets set only what differs, and ``insim --cfg job`` still shows
every key.
"""

from hydra.core.config_store import ConfigStore

from ..experiments.config import SCHEMA_NAME, Config

ConfigStore.instance().store(name=SCHEMA_NAME, node=Config)
