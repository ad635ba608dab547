"""Hydra structured configs built from the settings dataclasses, so that each default is written once.

The defaults of the training loop (`algos.training.TrainSettings`), the environment
(`envs.config.EnvConfig`, with `RewardConfig` and `RodSolverConfig`) and the agents
(`algos.sac.agent.SACConfig` with `NetworkSizes`, `algos.tdmpc2.config.TdMpc2Config`) live in those
dataclasses only. `register_schemas()` stores schema nodes of the YAML's shape in Hydra's
ConfigStore (group `schema`), generated from the dataclasses' fields, types and defaults; the YAML
files pull them in through their defaults lists (e.g. `- /schema/sac@_here_` in configs/algo/sac.yaml)
and hold only the values that differ. A composed config therefore lists every setting with its
value, a misspelt key in a YAML file or on the command line is refused by name, and a value of the
wrong type is refused with its key (`+key=value` still adds a key, which the dataclass builders then
refuse by name). Validation of values stays in the dataclasses' `__post_init__`
(`kernels.checks.require_valid`).

Where the YAML's layout differs from the dataclass, the schema follows the YAML: TrainSettings'
fields are split into `training.*`, `replay.*` (`replay.capacity` is `replay_capacity`) and the
algorithm's schedule keys; SAC's `agent:` is flat (NetworkSizes' fields next to SACConfig's); the
env's `options:` are EnvConfig's fields except `tasks` and `patients`, which come from `task` and
`env.patients`. Types are translated for OmegaConf: tuples become lists, `float` becomes int-or-float
(a YAML `330` stays 330), and elements of nested lists are left untyped (OmegaConf 2.3 cannot check them).

Call `register_schemas()` before Hydra composes `configs/config.yaml`: the entry points that use it
(scripts/train.py, scripts/pipeline.py) and `algos.training.compose_config` do.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, List, Optional, Union  # noqa: UP035  (OmegaConf reads typing's forms)

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from algos.sac.agent import SACConfig
from algos.sac.networks import NetworkSizes
from algos.tdmpc2.config import TdMpc2Config
from algos.training import REPLAY_FIELDS, SCHEDULE_FIELDS, TrainSettings
from envs.config import EnvConfig

#: EnvConfig fields that are not `env.options.*` keys: `task` and `env.patients` give them.
ENV_FIELDS_ELSEWHERE = ("tasks", "patients")


# ------------------------------------------------------------------------------------------ generation
def _schema_type(hint: Any, in_list: bool = False) -> Any:
    """The OmegaConf-checkable form of a dataclass field's type."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        inner = _schema_type(rest[0], in_list) if len(rest) == 1 else Any
        return Optional[inner] if len(rest) < len(args) else inner  # noqa: UP045
    if origin in (list, tuple):
        if in_list:
            return List[Any]  # noqa: UP006  (nested containers: elements unchecked)
        element = args[0] if args else Any
        return List[_schema_type(element, in_list=True)]  # noqa: UP006
    if hint is float:
        return Union[int, float]  # noqa: UP007  (a float field takes ints, as Python's numeric tower has it)
    if dataclasses.is_dataclass(hint):
        return schema_of(hint)
    return hint if hint in (int, str, bool) else Any


def _schema_default(field: dataclasses.Field, schema_type: Any) -> dataclasses.Field:
    """A schema field with the dataclass field's default (MISSING, "???", where it has none)."""
    if field.default_factory is not dataclasses.MISSING:
        value = field.default_factory()
    elif field.default is not dataclasses.MISSING:
        value = field.default
    else:
        return dataclasses.field(default=MISSING)
    if dataclasses.is_dataclass(value):
        return dataclasses.field(default_factory=schema_type)  # its own schema, with the same defaults
    if isinstance(value, list | tuple):
        items = [list(v) if isinstance(v, tuple) else v for v in value]
        return dataclasses.field(default_factory=lambda: list(items))
    return dataclasses.field(default=value)


def schema_fields(cls: type, names: dict[str, str] | None = None, exclude: tuple[str, ...] = ()) -> list[tuple]:
    """`make_dataclass` field specs of `cls`'s fields: all but `exclude`, or those of `names`
    ({dataclass field: schema key}), with their types and defaults."""
    hints = typing.get_type_hints(cls)
    chosen = [f for f in dataclasses.fields(cls) if (f.name in names if names else f.name not in exclude)]
    specs = []
    for f in chosen:
        schema_type = _schema_type(hints[f.name])
        specs.append(((names or {}).get(f.name, f.name), schema_type, _schema_default(f, schema_type)))
    return specs


def make_schema(name: str, specs: list[tuple]) -> type:
    return dataclasses.make_dataclass(name, specs)


_SCHEMAS: dict[type, type] = {}


def schema_of(cls: type) -> type:
    """The schema of a dataclass whose fields map to keys one to one (nested dataclasses included)."""
    if cls not in _SCHEMAS:
        _SCHEMAS[cls] = make_schema(f"{cls.__name__}Schema", schema_fields(cls))
    return _SCHEMAS[cls]


# ------------------------------------------------------------------------------------------ the schemas
def _renamed(mapping: dict[str, str]) -> dict[str, str]:
    return {field: key for key, field in mapping.items()}


_TRAINING_ELSEWHERE = (*SCHEDULE_FIELDS, *REPLAY_FIELDS.values(), "seed")

#: `training:` of configs/config.yaml: TrainSettings but the schedule, replay and seed fields.
TrainingSchema = make_schema("TrainSettingsSchema", schema_fields(TrainSettings, exclude=_TRAINING_ELSEWHERE))

#: `replay:`: TrainSettings' replay fields under their keys, and the datasets that pre-fill the buffer.
ReplaySchema = make_schema(
    "ReplaySchema",
    [
        *schema_fields(TrainSettings, names=_renamed(REPLAY_FIELDS)),
        # trajectory datasets written by scripts/collect.py, added to the buffer before training
        ("seed_from", List[str], dataclasses.field(default_factory=list)),  # noqa: UP006
    ],
)


def algo_schema(name: str, agent_specs: list[tuple]) -> type:
    """`algo:` of one algorithm: `name`, the loop's schedule (TrainSettings' fields, per algorithm
    in configs/algo/<name>.yaml) and `agent:`, the agent's settings."""
    agent = make_schema(f"{name}AgentSchema", agent_specs)
    return make_schema(
        f"{name}AlgoSchema",
        [
            ("name", str, dataclasses.field(default=MISSING)),
            *schema_fields(TrainSettings, names={key: key for key in SCHEDULE_FIELDS}),
            ("agent", agent, dataclasses.field(default_factory=agent)),
        ],
    )


#: SAC's `agent:` is flat: NetworkSizes' fields next to SACConfig's (SACConfig.from_dict nests them).
SACSchema = algo_schema("SAC", [*schema_fields(NetworkSizes), *schema_fields(SACConfig, exclude=("networks",))])
TdMpc2Schema = algo_schema("TdMpc2", schema_fields(TdMpc2Config))

_EnvOptionsSchema = make_schema("EnvConfigSchema", schema_fields(EnvConfig, exclude=ENV_FIELDS_ELSEWHERE))

#: `env:` (configs/env/default.yaml); its values are there: they belong to no dataclass.
EnvSchema = make_schema(
    "EnvSchema",
    [
        ("num_envs", int, dataclasses.field(default=MISSING)),
        ("device", str, dataclasses.field(default=MISSING)),
        ("patients", Any, dataclasses.field(default=MISSING)),  # "all" or a list of patient ids
        ("options", _EnvOptionsSchema, dataclasses.field(default_factory=_EnvOptionsSchema)),
    ],
)

#: ConfigStore names in group `schema`: configs/config.yaml, algo/*.yaml and env/default.yaml use them.
SCHEMAS = {
    "training": TrainingSchema,
    "replay": ReplaySchema,
    "sac": SACSchema,
    "tdmpc2": TdMpc2Schema,
    "env": EnvSchema,
}


def register_schemas() -> None:
    """Store the schemas in Hydra's ConfigStore (group `schema`); calling it again changes nothing."""
    store = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        store.store(group="schema", name=name, node=node)
