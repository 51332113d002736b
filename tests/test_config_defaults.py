"""config/config.yaml and the stage dataclasses' defaults say the same.

Every setting is written twice: as a field default of the stage's `*Params` dataclass (used by
the library, tests and benchmarks) and in config/config.yaml (what a workflow run uses). These
tests keep the two from drifting: for each config section a rule script builds a dataclass
from (`X.from_config(snakemake.params.<section>)`), every dataclass default must equal the
config value and every config key must be a field (or be listed below with who reads it).
The dataclasses are found by scanning src/heartmodel for `from_config`, so a new stage's
dataclass without a config section here fails `test_every_from_config_dataclass_is_mapped`.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "heartmodel"
CONFIG = yaml.safe_load((ROOT / "config" / "config.yaml").read_text(encoding="utf-8"))

# config section (key path) -> dataclass built from it (see workflow/rules/*.smk `params:` and
# the `from_config` call of the rule's script)
SECTIONS = {
    ("modality_detection",): "heartmodel.modality:ModalityParams",
    ("preprocess",): "heartmodel.preprocess:PreprocessParams",
    ("segmentation",): "heartmodel.segmentation.infer:InferParams",
    ("segmentation", "import"): "heartmodel.segmentation.labelmap_import:ImportParams",
    ("segmentation", "training"): "heartmodel.segmentation.train:TrainParams",
    ("cleanup",): "heartmodel.geometry.cleanup:CleanupParams",
    ("surface",): "heartmodel.geometry.surface:SurfaceParams",
    ("trim",): "heartmodel.geometry.trim:TrimParams",
    ("remesh",): "heartmodel.geometry.remesh:RemeshParams",
    ("tetmesh",): "heartmodel.geometry.tetmesh:TetmeshParams",
    ("registration",): "heartmodel.motion.registration:RegistrationParams",
    ("registration", "lv_prior"): "heartmodel.motion.lvprior:LVPriorParams",
    ("registration", "propagation"): "heartmodel.motion.propagate:PropagationParams",
    ("interpolation",): "heartmodel.motion.interpolate:InterpolationParams",
    ("simulation",): "heartmodel.svfsi.simulation:SimulationParams",
    ("qc",): "heartmodel.qc.params:QCParams",
}
# dataclasses with from_config that take the whole config and hold mapped sections as fields
AGGREGATES = {"heartmodel.geometry.pipeline:GeometryParams"}
# keys of a mapped section that are no field of its dataclass, and who reads them instead
TRAINING_CLI_KEYS = ("out", "cache", "phantom_cases", "phantom_seed", "phantom_frames", "val_cases", "val_seed",
                     "label_dirs", "label_table", "label_exclude", "label_variants", "val_label_variants",
                     "init_weights")  # workflow/scripts/train_segmentation.py DATA_KEYS
NOT_FIELDS = {
    ("segmentation",): {"threads"},                   # the segment rule's `threads:`
    ("segmentation", "training"): set(TRAINING_CLI_KEYS),  # command-line options of segmentation.train
    ("registration", "lv_prior"): {"enabled"},        # RegistrationParams.lv_prior_enabled
}
# top-level sections that are no dataclass: the function reading them is checked instead
FUNCTION_SECTIONS = {("demo",): "heartmodel.phantom.demo:make_demo_cohort"}


def _load(name: str):
    module, _, attr = name.partition(":")
    return getattr(importlib.import_module(module), attr)


def _section(path: tuple[str, ...]) -> dict:
    value = CONFIG
    for key in path:
        value = value[key]
    return value


def _plain(value):
    """Lists as tuples (dataclasses default to tuples, YAML gives lists), recursively."""
    if isinstance(value, (list, tuple)):
        return tuple(_plain(v) for v in value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _defaults(cls) -> dict:
    """Field name -> default (default_factory called) of a dataclass."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _compare(cls, section: dict, path: tuple[str, ...]) -> list[str]:
    """Disagreements between `cls`'s defaults and the config `section` (nested dataclasses too)."""
    problems = []
    name = ".".join(path)
    fields = {f.name for f in dataclasses.fields(cls)}
    subsections = {p[-1] for p in SECTIONS if p[:-1] == path}
    for key in sorted(set(section) - fields - NOT_FIELDS.get(path, set()) - subsections):
        problems.append(f"{name}.{key} is in config.yaml but no field of {cls.__name__}")
    for key, default in _defaults(cls).items():
        sub = path + (key,)
        if sub in SECTIONS:
            continue  # a section of its own, checked against its own dataclass
        if key not in section:
            problems.append(f"{name}.{key} ({cls.__name__} default {default!r}) is missing from config.yaml")
        elif dataclasses.is_dataclass(default):
            problems += _compare(type(default), section[key] or {}, sub)
        elif _plain(default) != _plain(section[key]):
            problems.append(f"{name}.{key}: {cls.__name__} default {default!r} != config.yaml {section[key]!r}")
    return problems


def _from_config_dataclasses() -> set[str]:
    """`module:Class` of every dataclass in src/heartmodel that defines `from_config`."""
    found = set()
    for path in sorted(SRC.rglob("*.py")):
        module = ".".join(("heartmodel",) + path.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__")
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.ClassDef):
                continue
            decorators = {ast.unparse(d).split("(")[0] for d in node.decorator_list}
            methods = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
            if decorators & {"dataclass", "dataclasses.dataclass"} and "from_config" in methods:
                found.add(f"{module}:{node.name}")
    return found


def test_every_from_config_dataclass_is_mapped():
    found = _from_config_dataclasses()
    assert found, "no dataclass with from_config found: has src/heartmodel moved?"
    missing = found - set(SECTIONS.values()) - AGGREGATES
    assert not missing, f"map these to their config section in SECTIONS: {sorted(missing)}"


def test_every_config_section_is_checked():
    sections = {(k,) for k, v in CONFIG.items() if isinstance(v, dict)}
    unchecked = sections - set(SECTIONS) - set(FUNCTION_SECTIONS)
    assert not unchecked, f"config sections without a dataclass check: {sorted(unchecked)}"


@pytest.mark.parametrize("path", sorted(SECTIONS), ids=".".join)
def test_dataclass_defaults_equal_config(path):
    cls = _load(SECTIONS[path])
    section = _section(path)
    problems = _compare(cls, section, path)
    assert not problems, "\n".join(problems)
    if hasattr(cls, "from_config"):
        cls.from_config(section)  # and the config section is accepted as it is


def test_aggregates_hold_the_mapped_dataclasses():
    for name in AGGREGATES:
        for key, default in _defaults(_load(name)).items():
            assert (key,) in SECTIONS and type(default) is _load(SECTIONS[(key,)]), (name, key)


def test_lv_prior_enabled_default_equals_config():
    from heartmodel.motion.registration import RegistrationParams

    assert RegistrationParams().lv_prior_enabled == CONFIG["registration"]["lv_prior"]["enabled"]


def test_training_command_line_defaults_equal_config():
    from heartmodel.segmentation.train import build_parser

    actions = {a.dest: a for a in build_parser()._actions}
    section = CONFIG["segmentation"]["training"]
    for key in TRAINING_CLI_KEYS:
        action = actions.get(key) or actions[key.removesuffix("s")]  # label_dirs: --label-dir (repeated)
        if action.required or action.default is None:
            continue  # --out, --cache: no default to drift
        assert _plain(action.default) == _plain(section[key]), \
            f"--{action.dest}: {action.default!r} != config.yaml {section[key]!r}"


@pytest.mark.parametrize("path", sorted(FUNCTION_SECTIONS), ids=".".join)
def test_function_defaults_equal_config(path):
    parameters = inspect.signature(_load(FUNCTION_SECTIONS[path])).parameters
    section = _section(path)
    for key, value in section.items():
        assert key in parameters, f"{'.'.join(path)}.{key} is no parameter of {FUNCTION_SECTIONS[path]}"
        default = parameters[key].default
        if default is not inspect.Parameter.empty:
            assert _plain(default) == _plain(value), f"{'.'.join(path)}.{key}: default {default!r} != {value!r}"
